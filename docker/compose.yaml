# zenoh router + localization service + replay client (+ a one-shot dataset generator).
#   docker compose -f docker/compose.yaml up --build
services:
  zenoh-router:
    image: eclipse/zenoh:1.10.2          # the official router image, same version as eclipse-zenoh in pyproject
    command: ["--no-multicast-scouting", "--listen", "tcp/0.0.0.0:7447"]
    ports: ["7447:7447"]
    restart: unless-stopped

  sim:                                   # generates the dataset once (resumable), then exits
    image: pureacl-service
    build: {context: .., dockerfile: docker/Dockerfile}
    entrypoint: ["pureacl"]
    command: ["sim", "--out", "/data/sim", "--towns", "1", "--test-towns", "1", "--no-progress"]
    volumes: ["pureacl-data:/data"]

  service:
    image: pureacl-service
    depends_on:
      zenoh-router: {condition: service_started}
      sim: {condition: service_completed_successfully}
    volumes: ["pureacl-data:/data", "pureacl-journal:/var/lib/pureacl"]
    restart: unless-stopped              # the journal makes restarts resume the same trajectory

  replay:
    image: pureacl-service
    depends_on:
      service: {condition: service_healthy}
    command: ["replay", "/data/sim", "--drive", "2030_01_02_drive_0000_sync", "--rate", "1.0",
              "--vehicle", "car1", "--mode", "client", "--connect", "tcp/zenoh-router:7447"]
    volumes: ["pureacl-data:/data:ro"]

  echo:
    image: pureacl-service
    depends_on:
      service: {condition: service_healthy}
    command: ["echo", "--mode", "client", "--connect", "tcp/zenoh-router:7447", "--tum", "/data/echo.tum",
              "--timeout", "600"]
    volumes: ["pureacl-data:/data"]

volumes:
  pureacl-data: {}
  pureacl-journal: {}
