# Prometheus of deploy/compose.yaml: scrapes both replicas' /metrics.
global:
  scrape_interval: 15s
scrape_configs:
  - job_name: iamri
    static_configs:
      - targets: ["iamri-a:9464", "iamri-b:9464"]
