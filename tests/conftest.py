import matplotlib

matplotlib.use("Agg")  # tests never open windows

import merge_env  # noqa: E402,F401  (registers MergeRamp-v0)
