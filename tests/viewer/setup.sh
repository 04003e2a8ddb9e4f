#!/usr/bin/env bash
# What the viewer tests (tests/viewer) need beyond Python: Debian's Chromium and Node.js (each installed with apt-get when
# missing), and the harness's npm packages -- the Foxglove Studio 1.48 web app, the TypeScript MCAP reader, the
# official Foxglove schemas -- in tests/viewer/node_modules, with npm's cache inside the repository.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
missing=()
command -v chromium >/dev/null || missing+=(chromium)
# npm ships with NodeSource's nodejs; Debian's npm package conflicts with it, so ask for npm only beside Debian's node.
command -v node >/dev/null || missing+=(nodejs npm)
command -v node >/dev/null && ! command -v npm >/dev/null && missing+=(npm)
if [ ${#missing[@]} -gt 0 ]; then
  echo "+ apt-get install ${missing[*]}"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
fi
if [ ! -d "$here/node_modules" ] || [ "$here/package-lock.json" -nt "$here/node_modules" ]; then
  echo "+ npm ci --prefix tests/viewer"
  npm ci --prefix "$here" --cache "$here/.npm-cache" --no-audit --no-fund --loglevel=error
  touch "$here/node_modules"
fi
