#!/bin/sh
# Make a private CA and the certificates of a site network (Zenoh TLS with mutual auth).
#   deploy/zenoh/make-certs.sh OUTDIR [ROUTER_HOST ...]
# Writes OUTDIR/ca.pem (+ ca.key: keep it offline), router.{pem,key}, unit.{pem,key},
# vehicle.{pem,key}, viewer.{pem,key}. The common names are what deploy/zenoh/router.json5's
# access control matches: CN=rspu-unit may publish on rspu/**, CN=rspu-vehicle may only
# subscribe and query; CN=rspu-viewer opens a unit's live view page ([view] tls_client_names),
# which serves HTTPS with view.{pem,key} (same SAN as the router: list the units' names too).
# ROUTER_HOST: names/addresses the router (and a unit's live view) is reached by (SAN; default
# localhost 127.0.0.1).
set -eu
out=${1:?usage: make-certs.sh OUTDIR [ROUTER_HOST ...]}
shift
days=${DAYS:-825}
mkdir -p "$out"
cd "$out"
umask 077
san=""
for h in "${@:-localhost}" 127.0.0.1; do
  case "$h" in
    *[!0-9.]*) san="${san:+$san,}DNS:$h" ;;
    *) san="${san:+$san,}IP:$h" ;;
  esac
done
[ -f ca.key ] || openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
  -keyout ca.key -out ca.pem -days "$days" -subj "/CN=rspu-site-ca" 2>/dev/null
leaf() {  # name CN extendedKeyUsage
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -keyout "$1.key" \
    -out "$1.csr" -subj "/CN=$2" 2>/dev/null
  printf 'basicConstraints=CA:FALSE\nkeyUsage=digitalSignature\nextendedKeyUsage=%s\nsubjectAltName=%s\n' \
    "$3" "$4" > "$1.ext"
  openssl x509 -req -in "$1.csr" -CA ca.pem -CAkey ca.key -CAcreateserial -out "$1.pem" \
    -days "$days" -extfile "$1.ext" 2>/dev/null
  rm -f "$1.csr" "$1.ext"
}
leaf router rspu-router serverAuth,clientAuth "$san"
leaf unit rspu-unit clientAuth "DNS:rspu-unit"
leaf vehicle rspu-vehicle clientAuth "DNS:rspu-vehicle"
leaf viewer rspu-viewer clientAuth "DNS:rspu-viewer"
leaf view rspu-view serverAuth "$san"
chmod 0644 ca.pem router.pem unit.pem vehicle.pem viewer.pem view.pem
echo "certificates in $out: ca.pem router.pem unit.pem vehicle.pem viewer.pem view.pem (+ keys)"
