#!/usr/bin/env bash
# Make sure SAPIEN finds a Vulkan device (it needs one even for physics-only work).
# - An NVIDIA driver brings its own Vulkan ICD: nothing to do.
# - Otherwise we need Mesa's software Vulkan (lavapipe) >= 24.3; older lavapipe lacks
#   VK_KHR_external_semaphore_fd, which SAPIEN requires (docs/sources.md, "The stack").
#   Debian 12 ships 22.3, so it comes from bookworm-backports; Debian 13 ships 25.x.
# As root this installs what is missing; otherwise it prints the exact command and fails.
set -euo pipefail

MIN_MESA=24.3
ICD_DIRS="/usr/share/vulkan/icd.d /etc/vulkan/icd.d"

has_nvidia_icd() {
  for d in $ICD_DIRS; do ls "$d"/nvidia_icd*.json >/dev/null 2>&1 && return 0; done
  return 1
}

mesa_version() {  # prints e.g. 25.0.7, or nothing when the package is absent
  dpkg-query -W -f='${db:Status-Status} ${Version}\n' mesa-vulkan-drivers 2>/dev/null \
    | awk '$1=="installed"{print $2}' | sed -E 's/^[0-9]+://; s/[-+~].*//'
}

version_ge() { [ "$(printf '%s\n%s\n' "$2" "$1" | sort -V | head -n1)" = "$2" ]; }

lavapipe_ok() {
  local v; v=$(mesa_version)
  # grep reads all of ldconfig's output (no -q): stopping early would SIGPIPE ldconfig and, under
  # pipefail, fail the check at random
  [ -n "$v" ] && version_ge "$v" "$MIN_MESA" && ldconfig -p 2>/dev/null | grep 'libvulkan.so.1' >/dev/null
}

if has_nvidia_icd; then
  echo "vulkan: NVIDIA Vulkan driver found"; exit 0
fi
if lavapipe_ok; then
  echo "vulkan: Mesa lavapipe $(mesa_version) found"; exit 0
fi
if ! command -v dpkg-query >/dev/null 2>&1; then
  echo "vulkan: no Vulkan driver found and this is not a Debian system." >&2
  echo "        Install Mesa's lavapipe (mesa-vulkan-drivers) >= $MIN_MESA or a GPU driver with Vulkan." >&2
  exit 1
fi

codename=$(. /etc/os-release && echo "${VERSION_CODENAME:-}")
case "$codename" in
  bookworm)
    # Reuse the mirror this machine's apt already uses for bookworm.
    list=/etc/apt/sources.list.d/o3f-bookworm-backports.sources
    mirror=$(grep -hE '^(URIs:|deb )' /etc/apt/sources.list.d/*.sources /etc/apt/sources.list 2>/dev/null \
             | grep -m1 -oE 'https?://[^ ]+/debian/?$' || true)
    if [ -z "$mirror" ]; then
      echo "vulkan: no Debian mirror found in /etc/apt/sources.list*; add bookworm-backports to apt yourself," >&2
      echo "        then run: apt-get install -t bookworm-backports mesa-vulkan-drivers libvulkan1" >&2
      exit 1
    fi
    prep="printf 'Types: deb\nURIs: $mirror\nSuites: bookworm-backports\nComponents: main\nSigned-By: /usr/share/keyrings/debian-archive-keyring.gpg\n' > $list && apt-get update"
    install="apt-get install -y -t bookworm-backports mesa-vulkan-drivers libvulkan1"
    ;;
  *)
    prep="apt-get update"
    install="apt-get install -y mesa-vulkan-drivers libvulkan1"
    ;;
esac

if [ "$(id -u)" != 0 ]; then
  echo "vulkan: SAPIEN needs a Vulkan device; none found (need Mesa lavapipe >= $MIN_MESA, have '$(mesa_version)')." >&2
  echo "        Run as root:" >&2
  echo "        sudo sh -c \"$prep && $install\"" >&2
  exit 1
fi

echo "vulkan: installing Mesa lavapipe >= $MIN_MESA ($codename)"
export DEBIAN_FRONTEND=noninteractive
sh -c "$prep" >/dev/null
sh -c "$install" >/dev/null
if ! lavapipe_ok; then
  echo "vulkan: installed mesa-vulkan-drivers $(mesa_version), still below $MIN_MESA" >&2
  exit 1
fi
echo "vulkan: Mesa lavapipe $(mesa_version) installed"
