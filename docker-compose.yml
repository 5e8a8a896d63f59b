# PitWatch on PostgreSQL. Start: PITWATCH_BOOTSTRAP_ADMIN_KEY=... POSTGRES_PASSWORD=... docker compose up -d
services:
  db:
    image: postgres:16
    environment:
      POSTGRES_USER: pitwatch
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}
      POSTGRES_DB: pitwatch
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U pitwatch -d pitwatch"]
      interval: 5s
      timeout: 5s
      retries: 20
    restart: unless-stopped

  api:
    build: .
    image: pitwatch:latest
    depends_on:
      db:
        condition: service_healthy
    environment:
      PITWATCH_DATABASE_URL: postgresql+psycopg://pitwatch:${POSTGRES_PASSWORD}@db:5432/pitwatch
      PITWATCH_BOOTSTRAP_ADMIN_KEY: ${PITWATCH_BOOTSTRAP_ADMIN_KEY:-}
      PITWATCH_COOKIE_SECURE: ${PITWATCH_COOKIE_SECURE:-false}
      PITWATCH_DATA_DIR: /data
      PITWATCH_PUBLIC_URL: ${PITWATCH_PUBLIC_URL:-http://localhost:8000}
      # e-mail: set the same PITWATCH_SMTP_* in api AND worker (a process without them
      # queues no mail for the incidents it records)
      # PITWATCH_SMTP_HOST: mail.example.org
      # PITWATCH_SMTP_USERNAME: pitwatch
      # PITWATCH_SMTP_PASSWORD: ${PITWATCH_SMTP_PASSWORD:-}
      # PITWATCH_SMTP_FROM: PitWatch <pitwatch@example.org>
    # several API processes share the one PostgreSQL
    command: ["pitwatch", "serve", "--workers", "${PITWATCH_API_WORKERS:-2}"]
    volumes:
      - pitwatch-data:/data
    ports:
      - "${PITWATCH_PORT:-8000}:8000"
    restart: unless-stopped

  worker:
    # webhook delivery; the API processes deliver too, and all of them share the
    # outbox safely (FOR UPDATE SKIP LOCKED)
    image: pitwatch:latest
    depends_on:
      db:
        condition: service_healthy
    environment:
      PITWATCH_DATABASE_URL: postgresql+psycopg://pitwatch:${POSTGRES_PASSWORD}@db:5432/pitwatch
      PITWATCH_PUBLIC_URL: ${PITWATCH_PUBLIC_URL:-http://localhost:8000}
      # e-mail: set the same PITWATCH_SMTP_* in api AND worker (a process without them
      # queues no mail for the incidents it records)
      # PITWATCH_SMTP_HOST: mail.example.org
      # PITWATCH_SMTP_USERNAME: pitwatch
      # PITWATCH_SMTP_PASSWORD: ${PITWATCH_SMTP_PASSWORD:-}
      # PITWATCH_SMTP_FROM: PitWatch <pitwatch@example.org>
    command: ["pitwatch", "worker"]
    restart: unless-stopped

volumes:
  pgdata:
  pitwatch-data:
