# syntax=docker/dockerfile:1
# One image for every aorta service: `docker run aorta robot --config …` (deploy/README.md).
# Build from the repository root:  docker build -f deploy/docker/Dockerfile -t aorta .

# 1. The dashboard (TypeScript + Vite; needs Node.js >= 20.19).
FROM node:22-bookworm-slim AS web
WORKDIR /src/services/gateway/web
COPY services/gateway/web/package.json services/gateway/web/package-lock.json ./
RUN npm ci --no-audit --no-fund --loglevel=error
COPY services/gateway/web/ ./
RUN npx --no-install tsc --noEmit && npx --no-install vite build --logLevel warn

# 2. The aorta binary (release profile, the lock file's exact dependencies).
FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked -p aorta-cli \
    && install -m 0755 target/release/aorta /usr/local/bin/aorta

# 3. The runtime: the binary, the dashboard, the clinic profiles; no compiler, no Node.js.
FROM debian:bookworm-slim
RUN apt-get update && apt-get install -y --no-install-recommends ca-certificates tini \
    && rm -rf /var/lib/apt/lists/* \
    && groupadd --system --gid 10001 aorta \
    && useradd --system --uid 10001 --gid aorta --home-dir /var/lib/aorta --shell /usr/sbin/nologin aorta \
    && install -d -o aorta -g aorta -m 0750 /var/lib/aorta /var/lib/aorta/data
COPY --from=build /usr/local/bin/aorta /usr/local/bin/aorta
COPY --from=web /src/services/gateway/web/dist /usr/share/aorta/web
COPY deploy/clinic /etc/aorta/clinic
USER aorta
WORKDIR /var/lib/aorta
# tini forwards SIGTERM: the planner closes its exam record and the recorder its file.
ENTRYPOINT ["/usr/bin/tini", "--", "aorta"]
CMD ["--help"]
