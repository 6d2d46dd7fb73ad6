# expect: 11 force_sensors[0].robot no robot named
name: x
robots:
  - name: arm
    type: kuka_fri
    port: 30200
force_sensors:
  - name: ft
    type: ati_netft
    host: 192.168.1.1
    robot: chisel_arm
