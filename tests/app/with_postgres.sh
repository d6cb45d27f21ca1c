#!/usr/bin/env bash
# Run a command with TEST_DATABASE_URL pointing at a throwaway PostgreSQL cluster
# (Debian's `postgresql` package; `apt-get install -y postgresql`), e.g.
#   tests/app/with_postgres.sh .venv/bin/python -m pytest -q -m postgres tests/app
# The cluster lives in a temporary directory and is removed afterwards.
set -euo pipefail
PGBIN=$(ls -d /usr/lib/postgresql/*/bin | sort -V | tail -1)
DIR=$(mktemp -d)
PORT=${PGPORT_TEST:-55439}
if [ "$(id -u)" = 0 ]; then
    chown postgres "$DIR"
    run() { su postgres -s /bin/bash -c "$1"; }
else
    run() { bash -c "$1"; }
fi
run "$PGBIN/initdb -D $DIR/data -A trust -U postgres" >/dev/null
run "$PGBIN/pg_ctl -D $DIR/data -o '-p $PORT -k $DIR -c listen_addresses=127.0.0.1' -l $DIR/log -w start" >/dev/null
cleanup() { run "$PGBIN/pg_ctl -D $DIR/data -m fast stop" >/dev/null 2>&1 || true; rm -rf "$DIR"; }
trap cleanup EXIT
TEST_DATABASE_URL="postgresql+psycopg://postgres@127.0.0.1:$PORT/postgres" "$@"
