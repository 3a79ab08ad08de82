#!/usr/bin/env bash
# Warp on the GPU machine. warp-lang's wheel (149 MB) is more than one device call may carry
# (64 MiB), so its core library travels xz-compressed in parts over consecutive calls on one
# warm machine (git-ignored .warp1/ .warp2/ .warp3/, made here by `make warp-parts`, i.e.
# `gpu_stage_warp.sh pack WHEEL`). On the GPU machine each call stashes its parts in
# /tmp/wstage; once all are there the package is assembled in /tmp/site.
set -u
want=d3e8348148d1947ba88a4a21f363395bf2ff2a7f  # sha1 of warp.so.xz (warp-lang 1.19.0)
if [ "${1:-}" = pack ]; then
    whl=${2:?wheel}; tmp=$(mktemp -d)
    unzip -q "$whl" -d "$tmp/tree" -x 'warp/examples/*' 'warp/tests/*' 'warp/bin/warp-clang.so'
    xz -T2 -6 -c "$tmp/tree/warp/bin/warp.so" > "$tmp/warp.so.xz" && rm "$tmp/tree/warp/bin/warp.so"
    (cd "$tmp" && split -b 16M -d warp.so.xz p && tar cJf pytree.tar.xz -C tree .)
    rm -rf .warp1 .warp2 .warp3 && mkdir -p .warp1 .warp2 .warp3
    mv "$tmp"/p00 .warp1/ && mv "$tmp"/p01 "$tmp"/p02 "$tmp"/p03 .warp2/
    mv "$tmp"/p04 "$tmp"/pytree.tar.xz .warp3/ && rm -rf "$tmp"
    echo "sha1 $(cat .warp1/p00 .warp2/p0? .warp3/p04 | sha1sum | cut -d' ' -f1) (want $want)"
    exit 0
fi
mkdir -p /tmp/wstage
for d in .warp1 .warp2 .warp3; do [ -d "$d" ] && cp "$d"/* /tmp/wstage/; done
[ -f /tmp/site/warp/bin/warp.so ] && { echo "warp: installed"; exit 0; }
parts=$(ls /tmp/wstage/p0? 2>/dev/null | wc -l)
if [ "$parts" -lt 5 ] || [ ! -f /tmp/wstage/pytree.tar.xz ]; then
    echo "warp: $parts/5 parts staged"; exit 0
fi
got=$(cat /tmp/wstage/p0? | sha1sum | cut -d' ' -f1)
[ "$got" = "$want" ] || { echo "warp: parts corrupt ($got)"; exit 1; }
mkdir -p /tmp/site && tar xJf /tmp/wstage/pytree.tar.xz -C /tmp/site
mkdir -p /tmp/site/warp/bin && cat /tmp/wstage/p0? | xz -d > /tmp/site/warp/bin/warp.so
echo "warp: assembled $(du -sh /tmp/site/warp | cut -f1)"
