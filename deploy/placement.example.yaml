# Which coordinator shards serve which fleets: read by `pmpc coordinator route`
# (docs/coordinators.md). Check it with `pmpc config check deploy/placement.example.yaml`.
kind: placement
router: {listen: 0.0.0.0:7443}              # the one address every robot dials
health: {inter_ms: 100, fall: 2, rise: 2}   # optional; these are the defaults
shards:
  s1: {address: 10.0.0.2:7443, http: 10.0.0.2:9100}   # TLS port, operations port
  s2: {address: 10.0.0.3:7443, http: 10.0.0.3:9100}
fleets:                                     # fleet id -> its primary and its standby
  platoon4-robot: {primary: s1, standby: s2}
  fleet-b: {primary: s2, standby: s1}
