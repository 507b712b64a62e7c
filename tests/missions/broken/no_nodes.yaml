name: nonodes
