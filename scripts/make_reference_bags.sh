#!/bin/sh
# Record the reference bags in bags/ (live 10 s runs of the default cases, see
# pneumatic_control/bag/reference.py) inside a loopback-only network namespace.
#   Usage: scripts/make_reference_bags.sh [--force] [NAME ...]      (from the repository root)
set -e
here=$(dirname "$(readlink -f "$0")")
root=$(dirname "$here")
py=${PYTHON:-"$root/.venv/bin/python"}
[ -x "$py" ] || py=python3
cd "$root"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export PYTHONPATH="$root${PYTHONPATH:+:$PYTHONPATH}"
exec "$here/isolated" "$py" -m pneumatic_control.bag.reference --out bags "$@"
