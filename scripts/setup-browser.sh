#!/usr/bin/env bash
# Set up the browser test (tests/test_browser.py, marker "browser") and scripts/recording_screenshots.py:
# Debian's chromium (no browser download) and the playwright package that drives it, on top of setup.sh.
# Then: .venv/bin/python -m pytest -m browser
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
if [ ! -x /usr/bin/chromium ]; then
  echo "setup-browser: installing Debian's chromium" >&2
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq >/dev/null && $SUDO apt-get install -y -qq chromium >/dev/null
fi
if ! .venv/bin/python -c "import playwright.sync_api" 2>/dev/null; then
  echo "setup-browser: installing playwright into .venv (it drives /usr/bin/chromium; no 'playwright install')" >&2
  .venv/bin/python -m pip install -q -e '.[browser]'
fi
/usr/bin/chromium --version
