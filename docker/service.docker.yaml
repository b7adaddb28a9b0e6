# Service config inside the container (see service/service.yaml for every key).
zenoh:
  mode: client
  connect: [tcp/zenoh-router:7447]
  multicast_scouting: false
  config_file: null              # mount a zenoh JSON5 file here for TLS / auth / access control
prefix: pureacl/v1
instance: svc-0
shard: ["*"]
vehicles:
  car1:
    calibration: /data/sim/logs/2030_01_02_drive_0000_sync/meta.json  # the test town of `pureacl sim --towns 1 --test-towns 1`
journal:
  path: /var/lib/pureacl/journal.sqlite
