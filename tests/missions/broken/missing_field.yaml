name: missingfield
nodes:
  - component: components.demo.nodes:Counter
