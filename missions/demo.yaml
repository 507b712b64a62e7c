# A small pipeline that shows the runtime: a seeded noisy source, a transform and a two-input node.
name: demo
description: counter -> scaler, adder(counter, scaler), all recorded
seed: 7
duration_s: 5
clock:
  rate_hz: 100
  real_time_factor: 1.0
nodes:
  - name: counter
    component: components.demo.nodes:Counter
    config: {rate_hz: 30, noise: 0.1}
  - name: scaler
    component: components.demo.nodes:Scaler
    config: {gain: 3}
    inputs: {value: counter/value}
  - name: adder
    component: components.demo.nodes:Adder
    inputs: {a: counter/value, b: scaler/scaled}
