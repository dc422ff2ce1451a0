#!/bin/sh
# Browser tests need Debian's chromium. Install it when missing and we are root (CI is);
# otherwise say how, and let the browser tests fail loudly rather than skip.
set -e
if [ -x /usr/bin/chromium ]; then exit 0; fi
if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
    echo "installing Debian chromium for the browser tests..."
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq >/dev/null
    apt-get install -y -qq chromium >/dev/null
else
    echo "warning: /usr/bin/chromium is missing; run 'sudo apt-get install chromium'" >&2
fi
