# expect: 3 robots a cell needs at least one robot
name: x
robots: []
