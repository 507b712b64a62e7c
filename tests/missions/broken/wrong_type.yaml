name: wrongtype
seed: "many"
nodes:
  - name: counter
    component: components.demo.nodes:Counter
    config: {rate_hz: fast}
