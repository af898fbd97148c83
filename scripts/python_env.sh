#!/usr/bin/env bash
# Makes target/python-venv: a virtual environment with python/requirements.txt (the
# iceoryx2 Python package, numpy) for python/houghlo_publisher.py and the tests that run
# it against `houghlo track` (tests/ipc.rs, tests/wire.rs find it there).
# PYTHON picks the interpreter (default python3, 3.8 or newer; 3.11+ to read --config).
set -euo pipefail
cd "$(dirname "$0")/.."
"${PYTHON:-python3}" -m venv target/python-venv
target/python-venv/bin/pip install --quiet --disable-pip-version-check -r python/requirements.txt
target/python-venv/bin/python3 -c "import iceoryx2, numpy"
echo "target/python-venv ready: target/python-venv/bin/python3 python/houghlo_publisher.py --help"
