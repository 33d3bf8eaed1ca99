# Two iamri-server replicas on one PostgreSQL template store, and Prometheus scraping both.
#   docker compose -f deploy/compose.yaml up --build
# Clients: iamri --server localhost:50051,localhost:50052 ...
name: iamri
services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: iamri
      POSTGRES_PASSWORD: iamri
      POSTGRES_DB: iamri
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "iamri", "-d", "iamri"]
      interval: 5s
      timeout: 3s
      retries: 10

  iamri-a: &replica
    build:
      context: ..
      dockerfile: deploy/Dockerfile
    image: iamri:0.1.0
    # Every interface, as the image's entrypoint already says: Prometheus scrapes iamri-a:9464.
    command: ["--listen=0.0.0.0", "--metrics-listen=0.0.0.0", "--metrics-port=9464",
              "--store=postgresql://iamri:iamri@postgres:5432/iamri", "--grace-period=10s"]
    depends_on:
      postgres:
        condition: service_healthy
    ports:
      - "50051:50051"
    read_only: true
    stop_grace_period: 15s
    restart: unless-stopped

  iamri-b:
    <<: *replica
    ports:
      - "50052:50051"

  prometheus:
    image: prom/prometheus:v2.45.0
    command: ["--config.file=/etc/prometheus/prometheus.yml"]
    volumes:
      - ./prometheus.yml:/etc/prometheus/prometheus.yml:ro
    ports:
      - "9090:9090"
    depends_on: [iamri-a, iamri-b]

volumes:
  postgres-data:
