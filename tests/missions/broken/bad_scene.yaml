name: badscene
clock: {provider: sim}
scene:
  screws: {count: 3, loose: 5}
  flatness: {bulges: many}
  mockup: {height_mm: 20}
nodes:
  - name: sim
    component: components.sim.node:Sim
