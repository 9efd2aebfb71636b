#!/usr/bin/env python3
# Checks that each vector force instance runs the contact law in vectors: every pair-loop function
# (sparse_pairs, and the bodies of contact_forces_impl) of the given objects must hold packed square
# roots or divisions on the instance's full-width registers. A loop GCC leaves scalar keeps the bits,
# so no other test sees it (8afedbb left the sparse law scalar for a day, docs/performance.md).
import re
import subprocess
import sys


def main():
    if len(sys.argv) < 4:
        sys.exit("usage: check_vector_code.py OBJDUMP REGISTER(zmm|ymm) OBJECT...")
    objdump, reg, objects = sys.argv[1], sys.argv[2], sys.argv[3:]
    packed = re.compile(r"\tv(sqrt|div)p[sd]\s.*%" + reg)
    failed = 0
    for obj in objects:
        text = subprocess.run([objdump, "-d", "--no-show-raw-insn", "-C", obj], capture_output=True, text=True,
                              check=True).stdout
        funcs = {}
        name = None
        for line in text.splitlines():
            m = re.match(r"^[0-9a-f]+ <(.*)>:$", line)
            if m:
                name = m.group(1) if re.search(r"(sparse_pairs|contact_forces_impl)<", m.group(1)) else None
                if name:
                    funcs[name] = [0, 0]
            elif name and "\t" in line:
                funcs[name][0] += 1
                funcs[name][1] += 1 if packed.search(line) else 0
        # The outer contact_forces_impl only opens the parallel region; its loops are in the body
        # GCC outlines from it (`._omp_fn`).
        loops = {k: v for k, v in funcs.items() if "sparse_pairs<" in k or "._omp_fn" in k}
        if not loops:
            print(f"{obj}: no pair-loop function found")
            failed += 1
        for k, (n, p) in sorted(loops.items()):
            ok = p > 0
            failed += 0 if ok else 1
            print(f"{'ok  ' if ok else 'FAIL'} {p:3d} packed sqrt/div on %{reg} in {n:5d} instructions: {k[:110]}")
    print(f"{failed} function(s) without the law in vectors (want 0)")
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
