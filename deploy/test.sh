#!/usr/bin/env bash
# Containerized tests with podman (no registry needed): a base image imported from a root
# filesystem built here (busybox-static and the glibc libraries the binary links), the image
# built from deploy/Dockerfile (target `prebuilt`) on that base, two replicas on loopback ports
# (below the kernel's ephemeral range, 32768-60999, where a client socket once held one),
# and the checks of deploy/README.md: health, /readyz, DetectHoles and PlanInsertion from the
# host on each replica; 200 requests spread over both while one replica gets SIGTERM (it must
# finish what it accepted and exit 0; the client retries refusals on the survivor: nothing
# lost); a non-root user; the image size. Everything it makes is removed by name, even when a
# check fails.
# usage: deploy/test.sh [HOLEPLAN_BINARY]   (default target/release/holeplan)
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${1:-target/release/holeplan}
NAME=holeplan-ctest
WORK=$(mktemp -d)
for pkg in podman buildah runc busybox-static; do
  dpkg -s "$pkg" >/dev/null 2>&1 || NEED="${NEED:-} $pkg"
done
if [ -n "${NEED:-}" ]; then
  apt-get install -y $NEED > "$WORK/apt.log" 2>&1 \
    || { apt-get update > /dev/null 2>&1 && apt-get install -y $NEED > "$WORK/apt.log" 2>&1; } \
    || { cat "$WORK/apt.log"; exit 1; }
fi
cat > "$WORK/containers.conf" <<'CONF'
[containers]
default_ulimits = ["nofile=20000:20000", "nproc=4096:4096"]
[engine]
runtime = "runc"
CONF
export CONTAINERS_CONF="$WORK/containers.conf"
cleanup() {
  podman rm -f "$NAME-a" "$NAME-b" >/dev/null 2>&1 || true
  podman rmi -f "localhost/$NAME-image" "localhost/$NAME-base" >/dev/null 2>&1 || true
  rm -rf "$WORK"
}
trap cleanup EXIT
cleanup_start() { podman rm -f "$NAME-a" "$NAME-b" >/dev/null 2>&1 || true; }
cleanup_start

echo "-- base image from busybox-static and the binary's libraries"
R="$WORK/rootfs"
mkdir -p "$R/bin" "$R/etc" "$R/tmp" "$R/lib64" "$R/lib/x86_64-linux-gnu"
cp /bin/busybox "$R/bin/busybox"
ln -s busybox "$R/bin/sh"
ln -s busybox "$R/bin/id"
for lib in $(ldd "$BIN" | awk '/=>/ {print $3} /ld-linux/ {print $1}'); do
  mkdir -p "$R$(dirname "$lib")"
  cp -L "$lib" "$R$lib"
done
echo "root:x:0:0::/root:/bin/sh" > "$R/etc/passwd"
echo "holeplan:x:10001:10001::/tmp:/bin/sh" >> "$R/etc/passwd"
printf 'root:x:0:\nholeplan:x:10001:\n' > "$R/etc/group"
chmod 1777 "$R/tmp"
tar -C "$R" -c . | podman import - "localhost/$NAME-base" > /dev/null

echo "-- image from deploy/Dockerfile (target prebuilt)"
C="$WORK/ctx"
mkdir -p "$C/target/release"
strip -o "$C/target/release/holeplan" "$BIN"
cp deploy/Dockerfile "$C/Dockerfile"
podman build -q -f "$C/Dockerfile" --target prebuilt --build-arg "BASE=localhost/$NAME-base" \
  -t "localhost/$NAME-image" "$C" > /dev/null
SIZE=$(podman image inspect "localhost/$NAME-image" --format '{{.Size}}')
echo "image size: $((SIZE / 1000000)) MB"
USER_ID=$(podman image inspect "localhost/$NAME-image" --format '{{.Config.User}}')
[ "${USER_ID%%:*}" = "10001" ] || { echo "image user is $USER_ID, not 10001"; exit 1; }

echo "-- two replicas"
podman run -d --name "$NAME-a" -p 127.0.0.1:25091:50051 -p 127.0.0.1:8611:8080 \
  -e HOLEPLAN_DRAIN_TIMEOUT_S=20 "localhost/$NAME-image" > /dev/null
podman run -d --name "$NAME-b" -p 127.0.0.1:25092:50051 -p 127.0.0.1:8612:8080 \
  "localhost/$NAME-image" > /dev/null
for port in 8611 8612; do
  for _ in $(seq 100); do curl -sf "http://127.0.0.1:$port/healthz" > /dev/null && break; sleep 0.2; done
  curl -sf "http://127.0.0.1:$port/healthz" > /dev/null
  curl -sf "http://127.0.0.1:$port/readyz" > /dev/null
done
RUN_UID=$(podman exec "$NAME-a" /bin/id -u)
[ "$RUN_UID" = "10001" ] || { echo "running as uid $RUN_UID"; exit 1; }
echo "running as uid $RUN_UID"
"$BIN" synth --demo --out "$WORK" > /dev/null 2>&1
for port in 25091 25092; do
  "$BIN" client detect data/scans/mosd_test64.pcd --server "http://127.0.0.1:$port" > "$WORK/d.json"
  python3 -c "import json,sys; d=json.load(open('$WORK/d.json')); sys.exit(0 if d['holes'] else 1)"
  "$BIN" client plan "$WORK/demo.pcd" --server "http://127.0.0.1:$port" > "$WORK/p.jsonl"
  grep -q '"summary"' "$WORK/p.jsonl"
  echo "replica on $port: detect and plan answered"
done

echo "-- 200 requests over both replicas, SIGTERM to one in the middle"
"$BIN" client spread data/scans/mosd_test64.pcd --requests 200 --concurrency 4 \
  --servers http://127.0.0.1:25091,http://127.0.0.1:25092 > "$WORK/spread.json" &
SPREAD=$!
sleep 2
podman stop -t 30 "$NAME-a" > /dev/null
CODE=$(podman inspect "$NAME-a" --format '{{.State.ExitCode}}')
SPREAD_RC=0
wait "$SPREAD" || SPREAD_RC=$?
cat "$WORK/spread.json"
[ "$SPREAD_RC" = "0" ] || { echo "client spread exited $SPREAD_RC"; exit 1; }
[ "$CODE" = "0" ] || { echo "the stopped replica exited $CODE"; podman logs "$NAME-a" | tail -20; exit 1; }
echo "stopped replica exited 0"
echo "container tests passed"
