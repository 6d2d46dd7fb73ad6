# expect: 2 <root> expected a mapping
- name: x
