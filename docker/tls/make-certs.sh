#!/usr/bin/env bash
# Make a private CA, a certificate for the Zenoh router and one per joining host, for Zenoh over
# mutual TLS between hosts (docs/deploy.md, "More than one host").
#   docker/tls/make-certs.sh OUT_DIR ROUTER_NAME[,NAME|IP...] [CLIENT_NAME ...]
#   docker/tls/make-certs.sh ./tls slam-main.lan,10.0.0.5 gpu-host-1 fpga-host-1
# OUT_DIR gets ca.pem (give it to every host), ca-key.pem (keep it off the hosts), router.pem /
# router-key.pem and <client>.pem / <client>-key.pem. The router's names (DNS or IP) go into its
# certificate's subjectAltName: clients check that the name they connect to is among them.
set -euo pipefail
[ $# -ge 2 ] || { sed -n '2,8p' "$0" >&2; exit 2; }
out=$1 router_names=$2; shift 2
mkdir -p "$out"
cd "$out"
umask 077
days=${CERT_DAYS:-825}

[ -f ca.pem ] || openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days 3650 \
    -subj "/CN=hetslam zenoh CA" -keyout ca-key.pem -out ca.pem \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null

san() {  # a,b,10.0.0.5 -> DNS:a,DNS:b,IP:10.0.0.5
    local IFS=, out=() n
    for n in $1; do
        if [[ $n =~ ^[0-9.]+$ || $n == *:* ]]; then out+=("IP:$n"); else out+=("DNS:$n"); fi
    done
    (IFS=,; echo "${out[*]}")
}

leaf() {  # leaf NAME CN SAN USAGE
    openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -subj "/CN=$2" \
        -keyout "$1-key.pem" -out "$1.csr" 2>/dev/null
    printf 'basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\nextendedKeyUsage=%s\nsubjectAltName=%s\n' \
        "$4" "$3" > "$1.ext"
    openssl x509 -req -in "$1.csr" -CA ca.pem -CAkey ca-key.pem -CAcreateserial -days "$days" \
        -extfile "$1.ext" -out "$1.pem" 2>/dev/null
    rm -f "$1.csr" "$1.ext"
    echo "$out/$1.pem: CN=$2, $3"
}

# The router both accepts (server) and, with mutual TLS, may dial other routers (client).
leaf router "${router_names%%,*}" "$(san "$router_names")" serverAuth,clientAuth
for c in "$@"; do leaf "$c" "$c" "DNS:$c" clientAuth; done
chmod 644 ca.pem ./*.pem 2>/dev/null; chmod 600 ./*-key.pem
