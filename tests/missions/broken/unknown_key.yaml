name: unknownkey
durration_s: 3
nodes:
  - name: counter
    component: components.demo.nodes:Counter
    confg: {rate_hz: 3}
