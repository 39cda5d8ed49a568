#!/usr/bin/env bash
# Build PX4's jMAVSim from sources you have fetched, outside this project's tree.
#
#   tools/build_jmavsim.sh JMAVSIM_SRC JMAVLIB_SRC [WORK_DIR]
#
# JMAVSIM_SRC, JMAVLIB_SRC: checkouts or git directories of PX4/jMAVSim and PX4/jMAVlib.
# WORK_DIR (default /tmp/jmavsim-build): where the sources are copied and built; nothing is
# written into this repository. Needs a JDK (java, javac) and Apache ant (Debian: default-jdk, ant).
# Prints the path of the runnable jar (export it as JMAVSIM_JAR for the `jmavsim` tests).
set -euo pipefail
src=${1:?JMAVSIM_SRC}; lib=${2:?JMAVLIB_SRC}; work=${3:-/tmp/jmavsim-build}
command -v ant >/dev/null || { echo "build_jmavsim: ant not found (apt-get install ant)" >&2; exit 2; }
command -v javac >/dev/null || { echo "build_jmavsim: javac not found (apt-get install default-jdk)" >&2; exit 2; }
rm -rf "$work"; mkdir -p "$work"
# A snapshot may lack its largest blobs (jMAVSim's 3D models and sky images, which the headless
# simulator never loads): check out everything that is there and say what is not.
checkout() {
    git clone -q --no-checkout "$1" "$2"
    git -C "$2" restore --source=HEAD :/ 2>&1 | sed -n 's/.*sha1 file of \(.*\) (.*/build_jmavsim: absent from the source: \1/p' >&2 || true
}
checkout "$src" "$work/jMAVSim"
rm -rf "$work/jMAVSim/jMAVlib"
checkout "$lib" "$work/jMAVSim/jMAVlib"
cd "$work/jMAVSim"
ant -q create_run_jar copy_res >&2
jar="$work/jMAVSim/out/production/jmavsim_run.jar"
test -f "$jar" || { echo "build_jmavsim: no jar at $jar" >&2; exit 1; }
echo "$jar"
