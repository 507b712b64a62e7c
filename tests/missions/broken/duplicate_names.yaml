name: dupes
nodes:
  - name: counter
    component: components.demo.nodes:Counter
  - name: counter
    component: components.demo.nodes:Counter
