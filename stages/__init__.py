"""Stage logic of the gnnnav pipeline, in packages that import only those below them
(README, Layout): geometry, artefacts, scenes, sim, nn, policies, exec, learn, evaluate.

Stage functions return data and never print or exit; the typer commands in
``gnnnav_cli`` validate paths, load configs, call them and write artefacts.
"""

import os
import sys

# numpy picks its float64 exp, log, tan, arccos, ... at import by the CPU's SIMD level, and the
# AVX-512 kernels differ from the AVX2 ones in the last bit. Car episodes are chaotic enough that
# this changed the car GNN's SR from 0.86 to 0.85 on the same 100 instances, so the pipeline pins
# numpy to its AVX2 kernels (x86-64-v3) unless the user set the variable, even to "" for native.
# It takes effect only if numpy is not imported yet; artefacts record what was in force (numpy_simd).
if "numpy" not in sys.modules:
    os.environ.setdefault("NPY_DISABLE_CPU_FEATURES", "X86_V4 AVX512_ICL AVX512_SPR")
