#!/usr/bin/env bash
# Refresh the web libraries the studio page ships (three.js and @pixiv/three-vrm, both MIT) from npm.
# Run by a maintainer when upgrading; the studio itself never needs Node or the network at run time.
#   kirikomi_assets/studio/refresh_vendor.sh [THREE_VERSION] [THREE_VRM_VERSION]
set -euo pipefail
three_version=${1:-0.187.0}
vrm_version=${2:-3.5.5}
here=$(cd "$(dirname "$0")" && pwd)
vendor="$here/static/vendor"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
cd "$work"
npm pack --silent "three@$three_version" "@pixiv/three-vrm@$vrm_version" >/dev/null
mkdir three vrm
tar xzf "three-$three_version.tgz" -C three
tar xzf "pixiv-three-vrm-$vrm_version.tgz" -C vrm
rm -rf "$vendor/three" "$vendor/three-vrm"
mkdir -p "$vendor/three/addons/loaders" "$vendor/three/addons/utils" "$vendor/three/addons/controls" "$vendor/three-vrm"
cp three/package/LICENSE "$vendor/three/LICENSE"
cp three/package/build/three.module.js three/package/build/three.core.js "$vendor/three/"
cp three/package/examples/jsm/loaders/GLTFLoader.js "$vendor/three/addons/loaders/"
cp three/package/examples/jsm/utils/BufferGeometryUtils.js three/package/examples/jsm/utils/SkeletonUtils.js \
   "$vendor/three/addons/utils/"
cp three/package/examples/jsm/controls/OrbitControls.js "$vendor/three/addons/controls/"
cp vrm/package/LICENSE "$vendor/three-vrm/LICENSE"
cp vrm/package/lib/three-vrm.module.min.js "$vendor/three-vrm/"
printf 'three %s\n@pixiv/three-vrm %s\n' "$three_version" "$vrm_version" > "$vendor/VERSIONS"
echo "vendored three $three_version and @pixiv/three-vrm $vrm_version into $vendor"
