# expect: 2 name refused YAML tag
name: !!python/object/apply:os.system ["echo pwned"]
robots:
  - name: arm
    type: kuka_fri
    port: 30200
