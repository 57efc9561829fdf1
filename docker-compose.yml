# Production-shaped deployment: Redis with AOF, the API, N GPU workers sharing one consumer group.
#   docker compose up --scale worker=4
services:
  redis:
    image: redis:7
    command: ["redis-server", "--appendonly", "yes", "--appendfsync", "everysec"]
    volumes: ["redis-data:/data"]

  api:
    build: .
    command: ["cadpose", "serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "0", "--api-workers", "2"]
    environment:
      REDIS_URL: redis://redis:6379/0
      CADPOSE_DATA_DIR: /data
    ports: ["8000:8000"]
    volumes: ["cadpose-data:/data"]
    depends_on: [redis]

  worker:
    build: .
    command: ["cadpose", "worker"]
    environment:
      REDIS_URL: redis://redis:6379/0
      CADPOSE_DATA_DIR: /data
    volumes: ["cadpose-data:/data"]
    depends_on: [redis]
    deploy:
      replicas: 2
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]

volumes:
  redis-data:
  cadpose-data:
