name: badcomponent
nodes:
  - name: ghost
    component: components.demo.nodes:DoesNotExist
  - name: other
    component: no_such_package.mod:Thing
