#!/bin/sh
# Make a private CA and the certificates of a site network (Zenoh TLS with mutual auth).
#   deploy/zenoh/make-certs.sh [-H ROUTER_HOST]... OUTDIR [SITE ...]
# Writes, each only if it is not there yet (so a new site is added by running it again):
#   OUTDIR/ca.pem (+ ca.key: keep it offline), router.{pem,key} (CN rspu-router),
#   vehicle.{pem,key} (CN rspu-vehicle), and per SITE a directory units/SITE/ holding
#   ca.pem, unit.pem, unit.key (CN rspu-unit-SITE): copy it to that unit's /etc/rspu/zenoh/certs/.
# The router's access rules (rspu router-acl SITE...) let CN=rspu-unit-SITE write only
# rspu/SITE/** and its ROS 2 keys; CN=rspu-vehicle may only subscribe and query.
# viewer.{pem,key} (CN rspu-viewer) opens a unit's live view page ([view] tls_client_names),
# which serves HTTPS with view.{pem,key} (same SAN as the router: list the units' names too).
# ROUTER_HOST: names/addresses the router is reached by (SAN; default localhost; 127.0.0.1 always).
# SITE: the unit's [site] id (letters, digits, _ and -; at most 54 characters).
set -eu
usage="usage: make-certs.sh [-H ROUTER_HOST]... OUTDIR [SITE ...]"
hosts=""
while getopts H: opt; do
  case "$opt" in
    H) hosts="$hosts $OPTARG" ;;
    *) echo "$usage" >&2; exit 2 ;;
  esac
done
shift $((OPTIND - 1))
if [ $# -lt 1 ]; then echo "$usage" >&2; exit 2; fi
out=$1
shift
for site in "$@"; do
  case "$site" in
    ""|*[!A-Za-z0-9_-]*) echo "make-certs.sh: '$site' is not a site id (letters, digits, _ and -)" >&2; exit 2 ;;
  esac
  if [ "${#site}" -gt 54 ]; then
    echo "make-certs.sh: site id '$site': at most 54 characters (CN rspu-unit-SITE <= 64)" >&2; exit 2
  fi
done
days=${DAYS:-825}
mkdir -p "$out"
cd "$out"
umask 077
san=""
for h in ${hosts:-localhost} 127.0.0.1; do
  case "$h" in
    *[!0-9.]*) san="${san:+$san,}DNS:$h" ;;
    *) san="${san:+$san,}IP:$h" ;;
  esac
done
if [ ! -f ca.key ]; then
  openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
    -keyout ca.key -out ca.pem -days "$days" -subj "/CN=rspu-site-ca" 2>/dev/null
  chmod 0644 ca.pem
fi
leaf() {  # file-stem CN extendedKeyUsage subjectAltName
  if [ -f "$1.pem" ]; then
    echo "kept $out/$1.pem (CN $2; delete it to issue a new one)"
    return 0
  fi
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -keyout "$1.key" \
    -out "$1.csr" -subj "/CN=$2" 2>/dev/null
  printf 'basicConstraints=CA:FALSE\nkeyUsage=digitalSignature\nextendedKeyUsage=%s\nsubjectAltName=%s\n' \
    "$3" "$4" > "$1.ext"
  openssl x509 -req -in "$1.csr" -CA ca.pem -CAkey ca.key -CAcreateserial -out "$1.pem" \
    -days "$days" -extfile "$1.ext" 2>/dev/null
  rm -f "$1.csr" "$1.ext"
  chmod 0644 "$1.pem"
  echo "issued $out/$1.pem (CN $2)"
}
leaf router rspu-router serverAuth,clientAuth "$san"
leaf vehicle rspu-vehicle clientAuth "DNS:rspu-vehicle"
leaf viewer rspu-viewer clientAuth "DNS:rspu-viewer"
leaf view rspu-view serverAuth "$san"
for site in "$@"; do
  mkdir -p "units/$site"
  chmod 0755 units "units/$site"
  leaf "units/$site/unit" "rspu-unit-$site" clientAuth "DNS:rspu-unit-$site"
  cp ca.pem "units/$site/ca.pem"
  chmod 0644 "units/$site/ca.pem"
done
