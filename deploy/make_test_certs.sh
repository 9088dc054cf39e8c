#!/usr/bin/env bash
# Test certificates for a TLS swarm (zenoh tls/ endpoints with mutual TLS): a CA, a router certificate and
# client certificates, all made with openssl. For tests and lab set-ups -- keep a real fleet's CA key offline.
#
#   deploy/make_test_certs.sh DIR [CLIENT_CN ...]
#
# DIR gets:
#   ca.pem, ca-key.pem                  the swarm's certificate authority
#   router.pem, router-key.pem          CN=swarmx-router, SAN localhost / 127.0.0.1 (+ $ROUTER_SANS)
#   <cn>.pem, <cn>-key.pem              one client certificate per CLIENT_CN (default: swarm-member intruder),
#                                       signed by the CA; zenoh's access control matches its CN
#   rogue-ca.pem, rogue.pem, rogue-key.pem   a client certificate from ANOTHER CA (the router must refuse it)
#
# ROUTER_SANS="DNS:ground.local,IP:192.168.1.10" adds names for a router reached over a real network.
set -euo pipefail
dir=${1:?usage: make_test_certs.sh DIR [CLIENT_CN ...]}
shift || true
clients=("$@")
[ ${#clients[@]} -gt 0 ] || clients=(swarm-member intruder)
days=${DAYS:-30}
mkdir -p "$dir"
cd "$dir"

ca() {  # ca NAME CN
  openssl req -x509 -newkey rsa:2048 -nodes -days "$days" -subj "/CN=$2" \
    -keyout "$1-key.pem" -out "$1.pem" >/dev/null 2>&1
}
leaf() {  # leaf NAME CN SANS CA_NAME EXT_USAGE
  openssl req -newkey rsa:2048 -nodes -subj "/CN=$2" -keyout "$1-key.pem" -out "$1.csr" >/dev/null 2>&1
  printf 'subjectAltName=%s\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=%s\n' \
    "$3" "$5" > "$1.ext"
  openssl x509 -req -in "$1.csr" -CA "$4.pem" -CAkey "$4-key.pem" -CAcreateserial -days "$days" \
    -extfile "$1.ext" -out "$1.pem" >/dev/null 2>&1
  rm -f "$1.csr" "$1.ext"
}

ca ca "swarmx test CA"
leaf router swarmx-router "DNS:localhost,IP:127.0.0.1${ROUTER_SANS:+,$ROUTER_SANS}" ca serverAuth,clientAuth
for cn in "${clients[@]}"; do
  leaf "$cn" "$cn" "DNS:$cn" ca clientAuth,serverAuth
done
ca rogue-ca "rogue CA"
leaf rogue swarm-member "DNS:swarm-member" rogue-ca clientAuth
rm -f ./*.srl
echo "certificates in $(pwd): ca.pem router.pem ${clients[*]/%/.pem} rogue.pem"
