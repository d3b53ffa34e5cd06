#!/usr/bin/env bash
# Installs the Debian libraries Choreo needs at run and test time, only those missing.
# As root it runs apt-get; otherwise it prints the exact command to run.
set -euo pipefail
packages=(libportaudio2 libsndfile1 libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri
          jackd2 xvfb xauth liblo-tools xdotool)  # (xdotool: the tests press real keys in the window)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
# A Debian system Python ships venv separately.
python3 -c "import ensurepip, venv" 2>/dev/null || missing+=(python3-venv)
[ ${#missing[@]} -eq 0 ] && exit 0
cmd="apt-get install -y --no-install-recommends ${missing[*]}"
if [ "$(id -u)" -ne 0 ]; then
  echo "Choreo needs system packages: sudo apt-get update && sudo $cmd" >&2
  exit 1
fi
export DEBIAN_FRONTEND=noninteractive
# jackd2 asks about real-time priority in a debconf prompt; answer it ahead.
echo "jackd2 jackd/tweak_rt_limits boolean false" | debconf-set-selections 2>/dev/null || true
apt-get update -qq
$cmd -qq
