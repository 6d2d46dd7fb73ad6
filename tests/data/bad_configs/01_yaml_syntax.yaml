# expect: 4 <root> YAML syntax
name: x
robots: [ {name: arm, type: kuka_fri
