name: badwiring
nodes:
  - name: counter
    component: components.demo.nodes:Counter
  - name: scaler
    component: components.demo.nodes:Scaler
    inputs: {value: counter/nothing}
  - name: adder
    component: components.demo.nodes:Adder
    inputs: {a: counter/value}
