#!/usr/bin/env bash
# Starts the built server on loopback and checks it as a user would: grpcurl (reflection
# `list` and `describe`, the health service, a DetectHoles call from JSON) and curl (/healthz,
# /readyz, /v1/status, /metrics, POST /v1/detect, the recent jobs and a picture). Then SIGTERM,
# which must drain and exit 0. Then the same binary with mutual TLS (certificates made here with
# openssl): grpcurl and curl with the CA and a client certificate, refused without one, and
# `holeplan probe` over HTTPS.
# usage: scripts/check_service.sh HOLEPLAN_BINARY GRPCURL_BINARY
set -euo pipefail
BIN=$1
GRPCURL=$2
GRPC=127.0.0.1:50561
HTTP=127.0.0.1:8581
WORK=$(mktemp -d)
"$BIN" serve --grpc-addr "$GRPC" --http-addr "$HTTP" --workers 2 > "$WORK/serve.log" 2>&1 &
PID=$!
cleanup() { kill "$PID" 2>/dev/null || true; rm -rf "$WORK"; }
trap cleanup EXIT
for _ in $(seq 100); do curl -sf "http://$HTTP/healthz" >/dev/null && break; sleep 0.1; done
echo "-- grpcurl list"
"$GRPCURL" -plaintext "$GRPC" list | tee "$WORK/list"
grep -q holeplan.v1.InsertionPlanner "$WORK/list"
grep -q grpc.health.v1.Health "$WORK/list"
"$GRPCURL" -plaintext "$GRPC" describe holeplan.v1.InsertionPlanner > "$WORK/describe"
grep -q PlanInsertion "$WORK/describe"
echo "-- health Check"
"$GRPCURL" -plaintext "$GRPC" grpc.health.v1.Health/Check | tee "$WORK/health"
grep -q SERVING "$WORK/health"
echo "-- DetectHoles from JSON (synthetic scene 1000 as an unorganized cloud)"
"$BIN" synth --out "$WORK" --count 1 --first-seed 1000 > /dev/null
python3 - "$WORK" <<'PY'
import base64, json, struct, sys
d = sys.argv[1]
lines = open(f"{d}/1000.ply").read().split("\n")
n = int([l for l in lines if l.startswith("element vertex")][0].split()[-1])
start = lines.index("end_header") + 1
pts = [tuple(map(float, l.split()[:3])) for l in lines[start:start + n]]
buf = b"".join(struct.pack("<3f", *p) for p in pts)
req = {"sensor": {"cloud": {"width": len(pts), "height": 1,
       "xyz_f32_le": base64.b64encode(buf).decode(),
       "intrinsics": {"fx": 525, "fy": 525, "cx": 319.5, "cy": 239.5}}}}
json.dump(req, open(f"{d}/detect.json", "w"))
PY
"$GRPCURL" -plaintext -max-msg-sz 67108864 -d @ "$GRPC" holeplan.v1.InsertionPlanner/DetectHoles \
  < "$WORK/detect.json" > "$WORK/detect.out"
python3 -c "import json,sys; d=json.load(open('$WORK/detect.out')); n=len(d.get('holes',[])); print('holes:', n); sys.exit(0 if n >= 1 else 1)"
echo "-- a bad request answers INVALID_ARGUMENT"
if "$GRPCURL" -plaintext -d '{"sensor":{"cloud":{"width":1,"height":1,"xyz_f32_le":"AAAA"}}}' \
  "$GRPC" holeplan.v1.InsertionPlanner/DetectHoles > "$WORK/bad" 2>&1; then
  echo "a bad request succeeded"; exit 1
fi
grep -q InvalidArgument "$WORK/bad"
echo "-- curl"
curl -sf "http://$HTTP/healthz"
curl -sf "http://$HTTP/readyz"
curl -sf "http://$HTTP/v1/status" | python3 -c "import json,sys; d=json.load(sys.stdin); print('status: workers', d['workers'], 'requests', d['requests'])"
# Into files first: `curl | grep -q` fails under pipefail when grep stops reading early.
curl -sf "http://$HTTP/metrics" > "$WORK/metrics"
grep -q 'holeplan_requests_total{method="DetectHoles",outcome="OK"}' "$WORK/metrics"
curl -sf -X POST --data-binary @data/scans/mosd_test64.pcd "http://$HTTP/v1/detect" > "$WORK/rest.json"
python3 -c "import json,sys; d=json.load(open('$WORK/rest.json')); n=len(d['holes']); print('POST /v1/detect holes:', n); sys.exit(0 if n >= 1 else 1)"
OVERLAY=$(curl -sf "http://$HTTP/v1/jobs/recent" | python3 -c "import json,sys; print([j['overlay'] for j in json.load(sys.stdin)['jobs'] if 'overlay' in j][0])")
curl -sf "http://$HTTP$OVERLAY" > "$WORK/overlay.svg"
head -c 5 "$WORK/overlay.svg" | grep -q '<'
echo "-- SIGTERM drains and exits 0"
kill -TERM "$PID"
wait "$PID"
echo "-- mutual TLS"
T=$WORK/tls
mkdir -p "$T"
openssl req -x509 -newkey rsa:2048 -nodes -days 2 -subj "/CN=holeplan check CA" \
  -keyout "$T/ca.key" -out "$T/ca.pem" 2>/dev/null
for who in server client; do
  openssl req -newkey rsa:2048 -nodes -subj "/CN=$who" -keyout "$T/$who.key" -out "$T/$who.csr" 2>/dev/null
  printf 'subjectAltName=IP:127.0.0.1,DNS:localhost\n' > "$T/$who.ext"
  openssl x509 -req -in "$T/$who.csr" -CA "$T/ca.pem" -CAkey "$T/ca.key" -CAcreateserial \
    -days 2 -extfile "$T/$who.ext" -out "$T/$who.pem" 2>/dev/null
done
HOLEPLAN_TLS_CLIENT_CA=$T/ca.pem \
  "$BIN" serve --grpc-addr "$GRPC" --http-addr "$HTTP" --workers 1 \
  --tls-cert "$T/server.pem" --tls-key "$T/server.key" > "$WORK/serve-tls.log" 2>&1 &
PID=$!
for _ in $(seq 100); do
  curl -sf --cacert "$T/ca.pem" --cert "$T/client.pem" --key "$T/client.key" \
    "https://$HTTP/healthz" >/dev/null && break
  sleep 0.1
done
"$GRPCURL" -cacert "$T/ca.pem" -cert "$T/client.pem" -key "$T/client.key" "$GRPC" list > "$WORK/list-tls"
grep -q holeplan.v1.InsertionPlanner "$WORK/list-tls"
if "$GRPCURL" -cacert "$T/ca.pem" "$GRPC" list > /dev/null 2>&1; then
  echo "mutual TLS served a client without a certificate"; exit 1
fi
if "$GRPCURL" -plaintext "$GRPC" list > /dev/null 2>&1; then
  echo "the TLS server answered plaintext gRPC"; exit 1
fi
curl -sf --cacert "$T/ca.pem" --cert "$T/client.pem" --key "$T/client.key" "https://$HTTP/v1/status" > /dev/null
if curl -sf --cacert "$T/ca.pem" "https://$HTTP/healthz" > /dev/null 2>&1; then
  echo "mutual TLS served curl without a client certificate"; exit 1
fi
"$BIN" probe --url "https://127.0.0.1:${HTTP##*:}/healthz" --ca "$T/ca.pem" --cert "$T/client.pem" --key "$T/client.key"
kill -TERM "$PID"
wait "$PID"
echo "service checks passed"
