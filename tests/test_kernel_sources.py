"""Source rules of kernels/*.cl that no local OpenCL compiler checks.

A pointer declared in a function body without an address space is ``__private`` in OpenCL C 1.2 and
``__generic`` in OpenCL C 2.0+ where the device supports the generic address space. Passed on to a
parameter declared as an array (``float8 s[28]``, a ``__private`` pointer), the generic one does not
compile: a newer PoCL on an Intel Xeon refused normal.cl for that (2026-12-24, the H100 host's PoCL CPU
device), while this project's PoCL 3.1 (OpenCL C 1.2) builds it. So local pointers name their address
space.
"""

import pathlib
import re

KERNELS = pathlib.Path(__file__).resolve().parents[1] / "kernels"
TYPES = r"(?:u?char|u?short|u?int|u?long|float|double|half|bool)(?:2|3|4|8|16)?"
# a declaration with an initialiser at the start of a statement: `[const] T *name =`
LOCAL_POINTER = re.compile(rf"^\s+(?:const\s+)?{TYPES}\s*\*\s*\w+\s*=")
SPACES = ("__global", "__local", "__constant", "__private", "global ", "local ", "constant ", "private ")


def test_local_pointers_name_their_address_space():
    bad = []
    for path in sorted(KERNELS.glob("*.cl")):
        for no, line in enumerate(path.read_text().splitlines(), 1):
            if LOCAL_POINTER.match(line) and not any(s in line for s in SPACES):
                bad.append(f"{path.name}:{no}: {line.strip()}")
    assert not bad, "pointers without an address space (generic in OpenCL C 2.0+):\n" + "\n".join(bad)


def test_the_rule_catches_the_case_it_is_for():
    assert LOCAL_POINTER.match("                float8 *s8 = s8all + 28 * tt;")
    assert LOCAL_POINTER.match("    const float *p = q;")
    assert not LOCAL_POINTER.match("INLINE int u_tile(const slab_t sl, const int k, int *kend) {")
