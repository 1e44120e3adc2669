#!/usr/bin/env bash
# make-certs.sh: a test certificate authority and the certificates of a HANES deployment.
#
#   deploy/make-certs.sh OUTDIR [--host IP|DNS]... [--run RUN] [--client CN]... [--days N] AGENT_ID...
#
# writes into OUTDIR (created, mode 700; keys mode 600):
#   ca.pem, ca.key                 the CA (keep ca.key off the machines that only run agents)
#   router.pem, router.key         the router: SAN = every --host (default 127.0.0.1 and localhost)
#   launcher.pem/.key              client, CN "launcher"
#   recorder.pem/.key              client, CN "recorder"
#   agent-<id>.pem/.key            client, CN "agent-<id>", one per AGENT_ID
#   <CN>.pem/.key                  client, one per --client CN (e.g. host-b, for a process hosting several agents)
#   dask-scheduler.pem/.key        with --dask: a campaign cluster's scheduler (SAN = every --host),
#   dask-worker.pem/.key           its workers and the sweep's client (`hanes sweep --cluster tls://...
#   dask-client.pem/.key           --cluster-certs OUTDIR`); Dask uses each for both ends of a link
#
# With --run RUN every client CN gets the suffix "@RUN" (agent-1@RUN, launcher@RUN, ...):
# certificates for one run only, matching `make-configs.py --run RUN` (ACL scoped to hanes/RUN/**).
#
# Idempotent: an existing CA and existing certificates are kept (new ids are signed by the
# same CA); the router certificate is made again only when its --host list changed.
# These are TEST certificates (self-made CA, no revocation): for production use your own PKI
# with the same CNs.  Never commit OUTDIR.
set -euo pipefail

usage() {
    cat >&2 <<'EOF'
usage: deploy/make-certs.sh OUTDIR [--host IP|DNS]... [--run RUN] [--client CN]... [--dask] [--days N] AGENT_ID...

  OUTDIR          where to write ca.pem, router.pem, launcher.pem, recorder.pem, agent-<id>.pem (+ .key)
  --host H        router address to put in its certificate (repeatable; default 127.0.0.1 and localhost)
  --run RUN       per-run identities: CNs become agent-<id>@RUN, launcher@RUN, recorder@RUN
  --client CN     one more client certificate with this CN (repeatable), e.g. host-b
  --dask          also dask-scheduler, dask-worker and dask-client (a `hanes sweep --cluster tls://` cluster)
  --days N        validity (default 825)
  AGENT_ID...     the scenario's agent ids, e.g. 1 2 3 4

example: deploy/make-certs.sh /etc/hanes/certs --host 10.0.0.1 --host router.lab 1 2 3 4
EOF
    exit 2
}

command -v openssl >/dev/null || { echo "make-certs.sh: openssl not found (apt-get install openssl)" >&2; exit 1; }

[ $# -ge 1 ] || usage
case "$1" in -h|--help|-*) usage ;; esac
out=$1; shift
hosts=() clients=() ids=() run="" days=825 dask=0
while [ $# -gt 0 ]; do
    case "$1" in
        --host) [ $# -ge 2 ] || usage; hosts+=("$2"); shift 2 ;;
        --run) [ $# -ge 2 ] || usage; run=$2; shift 2 ;;
        --client) [ $# -ge 2 ] || usage; clients+=("$2"); shift 2 ;;
        --days) [ $# -ge 2 ] || usage; days=$2; shift 2 ;;
        --dask) dask=1; shift ;;
        -h|--help) usage ;;
        -*) echo "make-certs.sh: unknown option $1" >&2; usage ;;
        *) ids+=("$1"); shift ;;
    esac
done
[ ${#hosts[@]} -gt 0 ] || hosts=(127.0.0.1 localhost)
idre='^[A-Za-z0-9_-]+$'
for i in "${ids[@]}" ${run:+"$run"}; do
    [[ $i =~ $idre ]] || { echo "make-certs.sh: '$i' is not a HANES id (letters, digits, _ and - only)" >&2; exit 2; }
done
for c in "${clients[@]}"; do
    [[ $c =~ ^[A-Za-z0-9_.@-]+$ ]] || { echo "make-certs.sh: --client '$c': use letters, digits, . _ @ -" >&2; exit 2; }
done

umask 077
mkdir -p "$out"
cd "$out"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

newkey() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }

if [ ! -s ca.pem ] || [ ! -s ca.key ]; then
    newkey ca.key
    openssl req -x509 -new -key ca.key -sha256 -days "$days" -subj "/O=HANES/CN=HANES test CA" \
        -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
        -out ca.pem 2>/dev/null
    rm -f router.pem router.san  # anything signed by an old CA is useless now
    echo "make-certs.sh: new CA $out/ca.pem" >&2
fi

# sign NAME CN EXTFILE: NAME.key (kept if present) and NAME.pem signed by the CA
sign() {
    local name=$1 cn=$2 ext=$3
    [ -s "$name.key" ] || newkey "$name.key"
    openssl req -new -key "$name.key" -subj "/O=HANES/CN=$cn" -out "$tmp/$name.csr" 2>/dev/null
    openssl x509 -req -in "$tmp/$name.csr" -CA ca.pem -CAkey ca.key -CAcreateserial -sha256 -days "$days" \
        -extfile "$ext" -out "$name.pem" 2>/dev/null
    chmod 600 "$name.key"
    chmod 644 "$name.pem"
}

valid() {  # NAME.pem exists, is signed by this CA and has NAME.key's public key
    [ -s "$1.pem" ] && [ -s "$1.key" ] && openssl verify -CAfile ca.pem "$1.pem" >/dev/null 2>&1 &&
        [ "$(openssl x509 -in "$1.pem" -noout -pubkey)" = "$(openssl pkey -in "$1.key" -pubout)" ]
}

# the router: server (clients connect to it) and client (it may connect to other routers)
san=""
for h in "${hosts[@]}"; do
    if [[ $h =~ ^[0-9.]+$ || $h == *:* ]]; then san+="IP:$h,"; else san+="DNS:$h,"; fi
done
san=${san%,}
if ! valid router || [ "$(cat router.san 2>/dev/null)" != "$san" ]; then
    printf 'basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth,clientAuth\nsubjectAltName=%s\n' "$san" >"$tmp/router.ext"
    sign router router "$tmp/router.ext"
    echo "$san" >router.san
    chmod 644 router.san
    echo "make-certs.sh: router certificate for $san" >&2
fi

printf 'basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature\nextendedKeyUsage=clientAuth\n' >"$tmp/client.ext"
names=(launcher recorder)
for i in "${ids[@]}"; do names+=("agent-$i"); done
names+=("${clients[@]}")
made=()
for n in "${names[@]}"; do
    cn=$n${run:+@$run}
    file=$cn
    if ! valid "$file" || [ "$(openssl x509 -in "$file.pem" -noout -subject -nameopt multiline | sed -n 's/^ *commonName *= *//p')" != "$cn" ]; then
        sign "$file" "$cn" "$tmp/client.ext"
        made+=("$cn")
    fi
done
if [ "$dask" = 1 ]; then
    # Dask's TLS is mutual and each certificate serves both ends of a link (a worker listens too)
    printf 'basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth,clientAuth\nsubjectAltName=%s\n' "$san" >"$tmp/dask.ext"
    for n in dask-scheduler dask-worker dask-client; do
        if ! valid "$n"; then
            sign "$n" "$n" "$tmp/dask.ext"
            made+=("$n")
        fi
    done
fi
rm -f ca.srl
chmod 644 ca.pem
[ ${#made[@]} -eq 0 ] || echo "make-certs.sh: client certificates ${made[*]}" >&2
echo "make-certs.sh: $out: CA, router (${hosts[*]}), ${#names[@]} client identities${run:+ for run $run} ok" >&2
