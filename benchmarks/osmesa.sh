#!/bin/bash
# Mesa's software OpenGL (OSMesa) for the reference's dm_control renderer on a GPU host that has
# no GL library of its own (the lent hosts have neither EGL nor NVIDIA's GL: BENCHMARKS.md).
#   bash benchmarks/osmesa.sh download [DIR]   # here, where Debian's registry is reachable: .debs -> DIR (.gl)
#   source benchmarks/osmesa.sh unpack [DIR]   # there: unpack into /tmp/osmesa, export MUJOCO_GL and LD_LIBRARY_PATH
# DIR (about 42 MB) travels to the host as one of a run call's carried paths.
# libosmesa6 and what it needs beyond a base Ubuntu/Debian system (libLLVM and its own libraries).
packages="libosmesa6 libglapi-mesa libllvm15 libz3-4 libxml2 libicu72 libedit2 libbsd0 libmd0 libffi8 libtinfo6"
dir=${2:-.gl}
case "${1:-}" in
download)
  mkdir -p "$dir" && (cd "$dir" && apt-get download $packages) && ls "$dir" ;;
unpack)
  [ -f /tmp/osmesa/lib/libOSMesa.so ] || {
    mkdir -p /tmp/osmesa/root
    for deb in "$dir"/*.deb; do dpkg-deb -x "$deb" /tmp/osmesa/root || return 1; done
    ln -sfn /tmp/osmesa/root/usr/lib/x86_64-linux-gnu /tmp/osmesa/lib
    ln -sf libOSMesa.so.8 /tmp/osmesa/lib/libOSMesa.so  # the name PyOpenGL looks for
  }
  export MUJOCO_GL=osmesa LD_LIBRARY_PATH=/tmp/osmesa/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH} ;;
*)
  sed -n '2,6p' "${BASH_SOURCE[0]}"; return 2 2>/dev/null || exit 2 ;;
esac
