# expect: 1 <root> empty
