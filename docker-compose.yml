# Two ivnn instances sharing one PostgreSQL: one API, one job queue.
#   IVNN_API_TOKEN=change-me docker compose up --build
# then use either http://127.0.0.1:8081 or http://127.0.0.1:8082 (Bearer change-me).
services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: ivnn
      POSTGRES_PASSWORD: ivnn
      POSTGRES_DB: ivnn
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "ivnn", "-d", "ivnn"]
      interval: 5s
      timeout: 3s
      retries: 10

  ivnn-a:
    build: .
    depends_on:
      postgres:
        condition: service_healthy
    environment:
      IVNN_DATABASE_URL: postgres://ivnn:ivnn@postgres:5432/ivnn
      IVNN_INSTANCE_NAME: ivnn-a
      IVNN_API_TOKEN: ${IVNN_API_TOKEN:?set IVNN_API_TOKEN}
      IVNN_WORKERS: "2"
    ports:
      - "8081:8080"

  ivnn-b:
    build: .
    depends_on:
      postgres:
        condition: service_healthy
    environment:
      IVNN_DATABASE_URL: postgres://ivnn:ivnn@postgres:5432/ivnn
      IVNN_INSTANCE_NAME: ivnn-b
      IVNN_API_TOKEN: ${IVNN_API_TOKEN:?set IVNN_API_TOKEN}
      IVNN_WORKERS: "2"
    ports:
      - "8082:8080"

volumes:
  pgdata:
