name: publiclisten
bus:
  listen: ["tcp/0.0.0.0:7447"]
nodes:
  - name: counter
    component: components.demo.nodes:Counter
