name: broken
nodes:
  - name: a
    component: components.demo.nodes:Counter
   config: {rate_hz: 1}
