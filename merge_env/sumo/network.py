"""The scenario's road network for SUMO, built by ``netconvert`` from the scenario's config.

The main road runs east into a priority junction; the on-ramp joins it at 30 degrees on a road of
lower priority, so SUMO's junction model makes the ramp yield; both continue on one lane. The
conflict point is where the two roads' lanes through the junction end and the shared lane begins,
and every position is measured along a vehicle's route to it, so that ``z = z_c`` there on both
roads as in MergeRamp-v0. The network is built at run time into a cache directory named by a
SHA-256 of everything that defines it (the geometry, the netconvert options, the SUMO version), so
it is never stale, and written atomically (a directory renamed into place).
"""

from __future__ import annotations

import hashlib
import math
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

from merge_env.config import MergeRampConfig
from merge_env.sumo import sumo_home

RAMP_ANGLE = math.radians(30.0)
APPROACH_MARGIN = 10.0  # m of road before z = 0, so that z = 0 is on the edge, clear of its start
RAMP_STOP_OFFSET = 4.0  # m: the ramp's stop line this far before the junction, r_safe from the conflict point
OUT_LENGTH = 3000.0  # m of shared lane beyond the junction: no vehicle reaches its end in 40 s
NETCONVERT_OPTIONS = (
    "--no-turnarounds",
    "true",
    "--junctions.corner-detail",
    "0",
    "--default.junctions.radius",
    "0",
    "--junctions.limit-turn-speed",
    "-1",  # the ramp's 30 degree bend is not a turn a driver slows for
    "--no-warnings",
    "true",
)
CAR_FOLLOWING_MODELS = ("Krauss", "IDM", "EIDM")
GAP_ACCEPTANCE = (0.5, 1.0, 1.5, 2.0)
"""``jmTimegapMinor`` values (s) with a vehicle type each: SUMO takes junction-model parameters
from the type definition only, not through libsumo."""


def hdv_type(model: str, timegap_minor: float) -> str:
    """The id of the vehicle type of a car-following ``model`` and gap acceptance."""
    return f"hdv_{model}_{timegap_minor:g}"


@dataclass(frozen=True)
class Network:
    """A built network and how positions on it map to the scenario's ``z``.

    Attributes:
        directory: where the network (``net.net.xml``) and vehicle types (``types.rou.xml``) are.
        offsets: ``{"main": m, "ramp": m}``: the distance along each road's route from its first
            edge's start to ``z = 0``.
        edge_starts: per road, ``{edge_or_internal_lane_edge: distance from the route's start}``,
            for every edge a vehicle of that road drives on up to and including the shared lane.
    """

    directory: Path
    offsets: dict
    edge_starts: dict

    @property
    def net_file(self) -> Path:
        return self.directory / "net.net.xml"

    @property
    def routes_file(self) -> Path:
        return self.directory / "types.rou.xml"

    def z(self, road: str, edge: str, lane_position: float) -> float:
        """The scenario position (m) of a vehicle of ``road`` at ``lane_position`` on ``edge``."""
        return self.edge_starts[road][edge] + lane_position - self.offsets[road]

    def lane_position(self, road: str, z: float) -> tuple[str, float]:
        """The lane and position on it of a vehicle of ``road`` at scenario position ``z`` (m), on
        the road's first edge (``z`` below the conflict point)."""
        return f"{road}_0", z + self.offsets[road]


def network_sources(config: MergeRampConfig) -> dict[str, str]:
    """The plain-XML nodes, edges and vehicle types of the scenario's network."""
    approach = config.conflict_point + APPROACH_MARGIN
    rx, ry = -approach * math.cos(RAMP_ANGLE), -approach * math.sin(RAMP_ANGLE)
    nodes = (
        "<nodes>\n"
        f'  <node id="main_start" x="{-approach:.3f}" y="0" type="priority"/>\n'
        f'  <node id="ramp_start" x="{rx:.3f}" y="{ry:.3f}" type="priority"/>\n'
        '  <node id="merge" x="0" y="0" type="priority"/>\n'
        f'  <node id="end" x="{OUT_LENGTH:.1f}" y="0" type="priority"/>\n'
        "</nodes>\n"
    )
    edges = (
        "<edges>\n"
        '  <edge id="main" from="main_start" to="merge" priority="2" numLanes="1" speed="40"/>\n'
        '  <edge id="ramp" from="ramp_start" to="merge" priority="1" numLanes="1" speed="40">\n'
        f'    <stopOffset value="{RAMP_STOP_OFFSET}" vClasses="all"/>\n'
        "  </edge>\n"
        '  <edge id="out" from="merge" to="end" priority="2" numLanes="1" speed="40"/>\n'
        "</edges>\n"
    )
    lo, hi = config.cav_accel
    cav = f'accel="{hi}" decel="{-lo}" emergencyDecel="{-lo}" sigma="0" length="5" minGap="0"'
    types = [f'<routes>\n  <vType id="cav" {cav}/>']
    for model in CAR_FOLLOWING_MODELS:
        for gap in GAP_ACCEPTANCE:
            types.append(
                f'  <vType id="{hdv_type(model, gap)}" carFollowModel="{model}" length="5" jmTimegapMinor="{gap}"/>'
            )
    types += ['  <route id="main" edges="main out"/>', '  <route id="ramp" edges="ramp out"/>', "</routes>\n"]
    return {"nodes.nod.xml": nodes, "edges.edg.xml": edges, "types.rou.xml": "\n".join(types)}


def _version() -> str:
    import sumo

    return getattr(sumo, "__version__", "unknown")


def cache_root() -> Path:
    """``$MERGE_RAMP_CACHE`` or ``$XDG_CACHE_HOME/merge-ramp`` (``~/.cache/merge-ramp``)."""
    if os.environ.get("MERGE_RAMP_CACHE"):
        return Path(os.environ["MERGE_RAMP_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "merge-ramp"


def build_network(config: MergeRampConfig, cache: Path | None = None) -> Path:
    """The directory of the scenario's network, built with ``netconvert`` if not cached yet."""
    sources = network_sources(config)
    key = hashlib.sha256(repr((sorted(sources.items()), NETCONVERT_OPTIONS, _version())).encode()).hexdigest()
    target = (cache or cache_root()) / "sumo" / key[:24]
    if (target / "net.net.xml").is_file():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(dir=target.parent, prefix=".build-"))
    try:
        for name, text in sources.items():
            (work / name).write_text(text)
        netconvert = Path(sumo_home()) / "bin" / "netconvert"
        cmd = [str(netconvert), "-n", "nodes.nod.xml", "-e", "edges.edg.xml", "-o", "net.net.xml", *NETCONVERT_OPTIONS]
        done = subprocess.run(
            cmd, cwd=work, capture_output=True, text=True, env={**os.environ, "SUMO_HOME": sumo_home()}
        )
        if done.returncode != 0:
            raise RuntimeError(f"netconvert failed building the SUMO network: {done.stderr.strip()[-500:]}")
        try:
            work.rename(target)
        except OSError:  # another process built it first: theirs is the same
            shutil.rmtree(work, ignore_errors=True)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    return target


def measure(directory: Path, libsumo, config: MergeRampConfig) -> Network:
    """The :class:`Network` of a loaded simulation: lane lengths read from SUMO itself."""
    starts, offsets = {}, {}
    for road in ("main", "ramp"):
        lane = f"{road}_0"
        via = next(link[4] for link in libsumo.lane.getLinks(lane) if link[0] == "out_0")
        length, internal = libsumo.lane.getLength(lane), libsumo.lane.getLength(via)
        starts[road] = {road: 0.0, libsumo.lane.getEdgeID(via): length, "out": length + internal}
        offsets[road] = length + internal - config.conflict_point
    return Network(directory, offsets, starts)
