#!/bin/sh
# A private CA and the service's certificate for HOST (a DNS name or an IP address), in ./certs.
# Usage: sh docs/secure/make_certs.sh service.example [days]
set -eu
HOST=${1:?usage: make_certs.sh HOST [days]}
DAYS=${2:-365}
mkdir -p certs && cd certs
case "$HOST" in *[!0-9.]*) SAN="DNS:$HOST" ;; *) SAN="IP:$HOST" ;; esac
openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -days "$DAYS" \
  -keyout ca.key -out ca.pem -subj "/CN=pureacl private CA"
openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
  -keyout service.key -out service.csr -subj "/CN=$HOST"
printf 'subjectAltName=%s\n' "$SAN" > san.ext
openssl x509 -req -in service.csr -CA ca.pem -CAkey ca.key -CAcreateserial -days "$DAYS" \
  -out service.pem -extfile san.ext
rm -f service.csr san.ext
echo "certs/ca.pem (give to every client), certs/service.key + certs/service.pem (the service only); keep ca.key offline"
