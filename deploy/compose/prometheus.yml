# Prometheus inside deploy/docker-compose.yml: scrapes the rspu service by its compose name.
global:
  scrape_interval: 5s
  evaluation_interval: 5s
rule_files:
  - rspu-alerts.yml
scrape_configs:
  - job_name: rspu
    static_configs:
      - targets: ["rspu:9108"]
        labels:
          site: univ-iowa
