# expect: 2 simulation need a 'simulation' section
name: x
robots:
  - name: arm
    type: pybullet
