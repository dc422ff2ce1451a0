#!/bin/sh
# The trainer's front-end library (three.js) is installed from npm. Install Debian's
# nodejs/npm when missing and we are root (CI is); otherwise say how.
set -e
if command -v npm >/dev/null 2>&1; then exit 0; fi
if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
    echo "installing Debian nodejs + npm for the browser trainer..."
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq >/dev/null
    apt-get install -y -qq nodejs npm >/dev/null
else
    echo "error: npm is missing; install Node.js (e.g. 'sudo apt-get install nodejs npm')" >&2
    exit 1
fi
