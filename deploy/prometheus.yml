# Scrape config for the unit's metrics endpoint (validated in tests with `promtool check config`).
global:
  scrape_interval: 5s
  evaluation_interval: 5s
rule_files:
  - rspu-alerts.yml
scrape_configs:
  - job_name: rspu
    static_configs:
      - targets: ["127.0.0.1:9108"]
        labels:
          site: demo
