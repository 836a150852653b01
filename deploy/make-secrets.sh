#!/usr/bin/env bash
# Makes a farm's secrets: three tokens (workers, clients, metrics scrapers) and a private
# CA with the coordinator's certificate, for deploy/compose.yaml (default folder
# deploy/secrets) or deploy/k8s (give deploy/k8s/secrets).
#
#   deploy/make-secrets.sh [DIR] [EXTRA_NAME...]
#
# The certificate names the coordinator as compose and Kubernetes address it
# (coordinator, rackfocus-coordinator[.rackfocus[.svc[.cluster.local]]]), localhost and
# 127.0.0.1; EXTRA_NAMEs (DNS names or IP addresses) are added, for clients outside.
# Tokens come from `rackfocus token` (RACKFOCUS names the binary; default: the one on
# PATH, else target/release/rackfocus), the certificates from openssl. An existing file is
# never overwritten: remove the folder to start again.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
dir="${1:-$here/secrets}"
shift || true
rf="${RACKFOCUS:-$(command -v rackfocus || echo "$here/../target/release/rackfocus")}"
[ -x "$rf" ] || { echo "make-secrets: no rackfocus binary at $rf (set RACKFOCUS)" >&2; exit 2; }
command -v openssl >/dev/null || { echo "make-secrets: openssl is not installed" >&2; exit 2; }
for f in worker-token client-token metrics-token ca.crt ca.key coordinator.crt coordinator.key; do
  if [ -e "$dir/$f" ]; then echo "make-secrets: $dir/$f exists; not overwriting" >&2; exit 2; fi
done
# The folder is the owner's alone; the files inside are readable by the container's user
# (uid 10001), which compose bind-mounts them for.
mkdir -p "$dir"
chmod 700 "$dir"
umask 022
for t in worker client metrics; do "$rf" token > "$dir/$t-token"; done
san="DNS:coordinator,DNS:rackfocus-coordinator,DNS:rackfocus-coordinator.rackfocus"
san="$san,DNS:rackfocus-coordinator.rackfocus.svc,DNS:rackfocus-coordinator.rackfocus.svc.cluster.local"
san="$san,DNS:localhost,IP:127.0.0.1"
for n in "$@"; do
  if [[ "$n" =~ ^[0-9.]+$ || "$n" == *:* ]]; then san="$san,IP:$n"; else san="$san,DNS:$n"; fi
done
openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days 3650 \
  -subj "/CN=rackfocus farm CA" -keyout "$dir/ca.key" -out "$dir/ca.crt" \
  -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
openssl req -new -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes \
  -subj "/CN=rackfocus-coordinator" -keyout "$dir/coordinator.key" -out "$dir/coordinator.csr" 2>/dev/null
openssl x509 -req -in "$dir/coordinator.csr" -CA "$dir/ca.crt" -CAkey "$dir/ca.key" \
  -CAcreateserial -days 825 -out "$dir/coordinator.crt" \
  -extfile <(printf 'subjectAltName=%s\nextendedKeyUsage=serverAuth\nkeyUsage=critical,digitalSignature\n' "$san") 2>/dev/null
rm -f "$dir/coordinator.csr" "$dir/ca.srl"
chmod 600 "$dir/ca.key"
chmod 644 "$dir/coordinator.key"  # read by the container user; the folder guards it
echo "make-secrets: wrote $dir (keep ca.key offline; the farm needs the rest)"
