"""Registers MergeRamp-v0 whenever gymnasium is imported, in any interpreter.

Gymnasium 1.x no longer loads the ``gymnasium.envs`` entry points, so a fresh process (a
``SubprocVecEnv`` worker started with spawn or forkserver, say) that calls
``gymnasium.make("MergeRamp-v0")`` without importing ``merge_env`` would not find the id.  The
installed ``merge_env_autoregister.pth`` imports this module at start-up; it only adds an import
hook, so start-up stays cheap, and the hook imports ``merge_env`` right after gymnasium.
"""

from __future__ import annotations

import importlib.abc
import importlib.util
import sys


class _AfterGymnasium(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname, path, target=None):
        if fullname != "gymnasium":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec("gymnasium")
        if spec is None or spec.loader is None:
            return spec
        exec_module = spec.loader.exec_module

        def exec_then_register(module):
            exec_module(module)
            try:
                from merge_env.registration import register_envs

                register_envs()
            except Exception:  # a broken install must not break gymnasium itself
                pass

        spec.loader.exec_module = exec_then_register
        return spec


if "gymnasium" not in sys.modules and not any(isinstance(f, _AfterGymnasium) for f in sys.meta_path):
    sys.meta_path.insert(0, _AfterGymnasium())
