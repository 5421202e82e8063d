import os
import sys
import warnings

# numpy's AVX-512 loops of cbrt, arccos, log and power (SVML) round differently, in the last bit,
# from the C library that the compiled kernels call, and the tests hold the two paths to the same
# bits: numpy runs its AVX2 loops here (docs/performance.md, "Bits across CPUs"). numpy reads this
# when it is first imported, so it is set before anything imports numpy.
AVX512 = "AVX512F AVX512CD AVX512_KNL AVX512_KNM AVX512_SKX AVX512_CLX AVX512_CNL AVX512_ICL AVX512_SPR X86_V4"
if "numpy" in sys.modules:  # a plugin imported it: on an AVX-512 CPU the bit-for-bit tests then fail
    warnings.warn("numpy was imported before tests/conftest.py could set NPY_DISABLE_CPU_FEATURES", stacklevel=1)
os.environ.setdefault("NPY_DISABLE_CPU_FEATURES", AVX512)

import gymnasium as gym  # noqa: E402 (after the setting above)
import matplotlib  # noqa: E402

import merge_env  # noqa: E402

matplotlib.use("Agg")  # tests never open windows
gym.register_envs(merge_env)
