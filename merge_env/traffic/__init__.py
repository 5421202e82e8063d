"""Traffic at the merge: streams of vehicles on both roads (``MergeRampTraffic-v0``)."""

from merge_env.traffic.config import FollowConfig, TrafficConfig, make_traffic_config
from merge_env.traffic.env import MergeRampTrafficEnv
from merge_env.traffic.parallel import parallel_env

__all__ = ["FollowConfig", "MergeRampTrafficEnv", "TrafficConfig", "make_traffic_config", "parallel_env"]
