# One intersection: the unit, a Zenoh router for the site, Prometheus. From the repo root:
#   docker compose -f deploy/docker-compose.yml up -d
# Edit deploy/compose/site.toml first (camera URL, [site], [camera]; see configs/site.example.toml).
# Vehicles connect to the router: tcp/<host>:7447 (for TLS + access control see deploy/zenoh/).
# Checked by tests/test_compose.py (images, ports, volumes, config paths; no Docker engine needed).
name: rspu

services:
  router:
    image: rspu:latest
    build: { context: .., dockerfile: Dockerfile }
    command: ["router", "--listen", "tcp/0.0.0.0:7447"]
    ports:
      - "7447:7447"          # vehicles and other units connect here
    restart: unless-stopped
    stop_signal: SIGTERM

  rspu:
    image: rspu:latest
    build: { context: .., dockerfile: Dockerfile }
    command: ["run", "--config", "/etc/rspu/site.toml", "--state", "/var/lib/rspu"]
    depends_on: [router]
    volumes:
      - ./compose/site.toml:/etc/rspu/site.toml:ro
      - rspu-state:/var/lib/rspu        # background, gain field, ...: survives upgrades
    ports:
      - "127.0.0.1:9108:9108"           # metrics, host loopback only
    restart: unless-stopped
    stop_signal: SIGTERM
    stop_grace_period: 10s
    # the shared-memory frame ring lives in /dev/shm: Docker's 64 MB default fits 4 slots of 960x960
    shm_size: "128m"

  prometheus:
    image: prom/prometheus:v2.42.0
    command: ["--config.file=/etc/prometheus/prometheus.yml", "--storage.tsdb.retention.time=30d"]
    volumes:
      - ./compose/prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - ./rspu-alerts.yml:/etc/prometheus/rspu-alerts.yml:ro
      - prometheus-data:/prometheus
    ports:
      - "127.0.0.1:9090:9090"
    depends_on: [rspu]
    restart: unless-stopped

volumes:
  rspu-state: {}
  prometheus-data: {}
