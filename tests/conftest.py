import gymnasium as gym
import matplotlib

import merge_env

matplotlib.use("Agg")  # tests never open windows
gym.register_envs(merge_env)
