# Redis plus two replicas of the service sharing its jobs.
#   docker compose up --build                 # two replicas on host ports 8080-8081
#   docker compose up --build --scale motion-design=3
# Any replica answers for any job (submit on one, poll on another).
services:
  redis:
    image: redis:7.4-alpine
    # Append-only with an fsync a second: jobs survive a restart of Redis.
    command: ["redis-server", "--appendonly", "yes", "--appendfsync", "everysec"]
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 2s
      retries: 5

  motion-design:
    build: .
    image: motion-design
    deploy:
      replicas: 2
    depends_on:
      redis:
        condition: service_healthy
    environment:
      MOTION_DESIGN_REDIS_URL: redis://redis:6379/0
      MOTION_DESIGN_JOB_LEASE: 10s
      MOTION_DESIGN_DRAIN_TIMEOUT: 20s
      # Set a token (or a file path, e.g. a mounted secret) to require
      # Authorization: Bearer on /v1; unset, the API is open.
      MOTION_DESIGN_API_TOKEN: ${MOTION_DESIGN_API_TOKEN:-}
    ports:
      - "8080-8089:8080"
    read_only: true
    security_opt:
      - no-new-privileges:true
    stop_grace_period: 30s
    healthcheck:
      test: ["CMD", "/usr/local/bin/motion-design", "healthcheck", "--url", "http://127.0.0.1:8080/readyz"]
      interval: 10s
      timeout: 3s
      start_period: 5s
      retries: 3

volumes:
  redis-data:
