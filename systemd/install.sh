#!/usr/bin/env bash
# Install UDS as a systemd service on the drone's computer (run as root, from a checkout of UDS):
#
#   sudo systemd/install.sh             # user, venv, /etc/uds/uds.toml, the unit; enabled, not started
#   sudo systemd/install.sh --uninstall # the unit, the venv and the user go; /etc/uds and the logs stay
#
# Idempotent: running it again upgrades the venv from this checkout and keeps an edited /etc/uds/uds.toml.
# Environment: UDS_PYTHON (default python3, ≥ 3.10), UDS_EXTRAS (pip extras, e.g. "train"; default none),
# UDS_PIP_ARGS (more pip install options), UDS_DESTDIR (a staging root for every path: packaging, tests).
set -euo pipefail

ROOT="${UDS_DESTDIR:-}"
PREFIX="$ROOT/opt/uds"
VENV="$PREFIX/venv"
ETC="$ROOT/etc/uds"
UNIT="$ROOT/etc/systemd/system/uds.service"
LOGS="$ROOT/var/log/uds"
SRC="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PY="${UDS_PYTHON:-python3}"
read -r -a PIP_ARGS <<< "${UDS_PIP_ARGS:-}"

say() { printf 'uds install: %s\n' "$*"; }
die() { printf 'uds install: %s\n' "$*" >&2; exit 1; }

[ "$(id -u)" -eq 0 ] || die "run as root (sudo $0)"

if [ "${1:-}" = "--uninstall" ]; then
    if systemctl list-unit-files uds.service >/dev/null 2>&1; then
        systemctl disable --now uds.service 2>/dev/null || true
    fi
    rm -f "$UNIT"
    systemctl daemon-reload
    rm -rf "$VENV"
    rmdir "$PREFIX" 2>/dev/null || true
    if id uds >/dev/null 2>&1; then
        userdel uds
    fi
    say "removed the unit, $VENV and the user uds; kept $ETC and $LOGS"
    exit 0
fi
[ -z "${1:-}" ] || die "unknown option $1 (--uninstall, or nothing)"

"$PY" -c 'import sys; sys.exit(sys.version_info < (3, 10))' \
    || die "$PY is older than 3.10 (mavsdk 4.1 needs ≥ 3.10; on JetPack 4 see the README)"

# A system user without a login, in the groups that own the serial ports and the cameras.
if ! id uds >/dev/null 2>&1; then
    useradd --system --home-dir /nonexistent --no-create-home --shell /usr/sbin/nologin uds
    say "created the user uds"
fi
usermod -a -G dialout,video uds

if [ ! -x "$VENV/bin/python" ]; then
    mkdir -p "$PREFIX"
    "$PY" -m venv "$VENV"
    say "created $VENV"
fi
spec="$SRC"
[ -z "${UDS_EXTRAS:-}" ] || spec="$SRC[$UDS_EXTRAS]"
"$VENV/bin/pip" install --quiet --upgrade "${PIP_ARGS[@]}" "$spec"
say "installed $("$VENV/bin/pip" show uds 2>/dev/null | sed -n "s/^Version: /uds /p") into $VENV"

install -d -m 0755 "$ETC"
if [ ! -e "$ETC/uds.toml" ]; then
    install -m 0644 "$SRC/systemd/uds.toml" "$ETC/uds.toml"
    say "wrote $ETC/uds.toml: set [course] track and [link] url before the first flight"
else
    say "kept your $ETC/uds.toml"
fi
install -d -m 0750 "$LOGS"
chown uds:uds "$LOGS"

install -d -m 0755 "$(dirname "$UNIT")"
install -m 0644 "$SRC/systemd/uds.service" "$UNIT"
systemctl daemon-reload
systemctl enable uds.service >/dev/null
say "enabled uds.service (start it with: systemctl start uds; watch it with: systemctl status uds)"
