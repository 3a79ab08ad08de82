#!/usr/bin/env bash
# warp-lang (the optional `warp` extra) for an offline GPU host reached through uploads of
# limited size. Its wheel is 149 MB, so its core library travels xz-compressed (-9e: 78 MB)
# in two parts, uploaded one after the other to the same host: .warp1/ (21 MB) beside the
# .whl/ wheels, then .warp2/ (the rest and the Python tree), both git-ignored and made here by
# `make warp-parts`, i.e. `gpu_stage_warp.sh pack WHEEL`. On the GPU host each run stashes
# the parts it finds in /tmp/wstage; once both are there the package is assembled in
# /tmp/site. A host that can install warp-lang directly needs none of this.
set -u
want=51193b033509df05827af095933de82c92c6ca4a  # sha1 of warp.so.xz (warp-lang 1.19.0, xz -9e)
if [ "${1:-}" = pack ]; then
    whl=${2:?wheel}; tmp=$(mktemp -d)
    unzip -q "$whl" -d "$tmp/tree" -x 'warp/examples/*' 'warp/tests/*' 'warp/bin/warp-clang.so'
    xz -T2 -9e -c "$tmp/tree/warp/bin/warp.so" > "$tmp/warp.so.xz" && rm "$tmp/tree/warp/bin/warp.so"
    (cd "$tmp" && head -c 21000000 warp.so.xz > p00 && tail -c +21000001 warp.so.xz > p01 \
        && tar cJf pytree.tar.xz -C tree .)
    rm -rf .warp[0-9] && mkdir -p .warp1 .warp2
    mv "$tmp"/p00 .warp1/ && mv "$tmp"/p01 "$tmp"/pytree.tar.xz .warp2/ && rm -rf "$tmp"
    echo "sha1 $(cat .warp1/p00 .warp2/p01 | sha1sum | cut -d' ' -f1) (want $want)"
    exit 0
fi
mkdir -p /tmp/wstage
for d in .warp1 .warp2; do [ -d "$d" ] && cp "$d"/* /tmp/wstage/; done
[ -f /tmp/site/warp/bin/warp.so ] && { echo "warp: installed"; exit 0; }
if [ ! -f /tmp/wstage/p00 ] || [ ! -f /tmp/wstage/p01 ] || [ ! -f /tmp/wstage/pytree.tar.xz ]; then
    echo "warp: $(ls /tmp/wstage | wc -l)/3 parts staged"; exit 0
fi
got=$(cat /tmp/wstage/p00 /tmp/wstage/p01 | sha1sum | cut -d' ' -f1)
[ "$got" = "$want" ] || { echo "warp: parts corrupt ($got)"; exit 1; }
mkdir -p /tmp/site && tar xJf /tmp/wstage/pytree.tar.xz -C /tmp/site
mkdir -p /tmp/site/warp/bin && cat /tmp/wstage/p00 /tmp/wstage/p01 | xz -d > /tmp/site/warp/bin/warp.so
echo "warp: assembled $(du -sh /tmp/site/warp | cut -f1)"
