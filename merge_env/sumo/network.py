"""The scenario's road network for SUMO, built by ``netconvert`` from the scenario's config.

The main road runs east into a priority junction; the on-ramp joins it at 30 degrees on a road of
lower priority, so SUMO's junction model makes the ramp yield; both continue on one lane. The
conflict point is where the two roads' lanes through the junction end and the shared lane begins,
and every position is measured along a vehicle's route to it, so that ``z = z_c`` there on both
roads as in MergeRamp-v0. The network is built at run time into a cache directory named by a
SHA-256 of everything that defines it (the geometry, the netconvert options, the SUMO version), so
it is never stale, and written atomically (a directory renamed into place).

A network may hold several copies of the junction (``copies``, for the vector env), far apart and
each with ids suffixed ``.k``. SUMO gives each lane its own random number generator, seeded with
``--seed`` plus the lane's place in the network file; the copies' edges are written copy by copy,
in the order of a single copy's, so copy ``k``'s lanes draw the numbers a single copy's would
with the seed raised by ``k`` times the lanes of a copy (:func:`sumo_seed`).
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
import shutil
import subprocess
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from merge_env.config import MergeRampConfig
from merge_env.sumo import sumo_home

RAMP_ANGLE = math.radians(30.0)
APPROACH_MARGIN = 10.0  # m of road before z = 0, so that z = 0 is on the edge, clear of its start
RAMP_STOP_OFFSET = 4.0  # m: the ramp's stop line this far before the junction, r_safe from the conflict point
OUT_LENGTH = 3000.0  # m of shared lane beyond the junction: no vehicle reaches its end in 40 s
POSTPROCESS_VERSION = 1  # of what is done to netconvert's output (_group_by_copy); part of the cache key
COPY_SPACING = 500.0  # m between the copies of the junction in a network of several
SEED_PERIOD = 10**8  # episode seeds are taken modulo this, so SUMO's 32-bit seeds never overflow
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
EIDM_EXACT = ' sigmaerror="0" sigmagap="0" sigmaleader="0"'
"""EIDM's estimation and driving errors draw from a generator all of SUMO's vehicles share (not
their lane's), so copies of the junction would drive apart: they are off, and EIDM drivers are
deterministic (Krauss's imperfection ``sigma`` draws from its lane's generator)."""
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
            for every edge of every copy a vehicle of that road drives on up to and including the
            shared lane.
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

    def lane_position(self, road: str, z: float, copy: int = 0) -> tuple[str, float]:
        """The lane and position on it of a vehicle of ``road`` in ``copy`` at scenario position
        ``z`` (m), on the road's first edge (``z`` below the conflict point)."""
        return f"{road}.{copy}_0", z + self.offsets[road]


def sumo_seed(seed: int, lanes: int) -> int:
    """SUMO's ``--seed`` for an episode seed: lane ``j`` draws from a generator seeded ``--seed + j``,
    so copy ``k`` of a network seeded for ``s`` (``lanes`` a copy) draws as one copy seeded for
    ``s + k``."""
    return lanes * (int(seed) % SEED_PERIOD)


def network_sources(config: MergeRampConfig, copies: int = 1) -> dict[str, str]:
    """The plain-XML nodes, edges and vehicle types of a network of ``copies`` junctions."""
    approach = config.conflict_point + APPROACH_MARGIN
    rx, ry = -approach * math.cos(RAMP_ANGLE), -approach * math.sin(RAMP_ANGLE)
    nodes, edges, routes = ["<nodes>"], ["<edges>"], []
    for k in range(copies):
        y = k * COPY_SPACING
        nodes += [
            f'  <node id="main_start.{k}" x="{-approach:.3f}" y="{y:.1f}" type="priority"/>',
            f'  <node id="ramp_start.{k}" x="{rx:.3f}" y="{y + ry:.3f}" type="priority"/>',
            f'  <node id="merge.{k}" x="0" y="{y:.1f}" type="priority"/>',
            f'  <node id="end.{k}" x="{OUT_LENGTH:.1f}" y="{y:.1f}" type="priority"/>',
        ]
        edges += [
            f'  <edge id="main.{k}" from="main_start.{k}" to="merge.{k}" priority="2" numLanes="1" speed="40"/>',
            f'  <edge id="ramp.{k}" from="ramp_start.{k}" to="merge.{k}" priority="1" numLanes="1" speed="40">',
            f'    <stopOffset value="{RAMP_STOP_OFFSET}" vClasses="all"/>',
            "  </edge>",
            f'  <edge id="out.{k}" from="merge.{k}" to="end.{k}" priority="2" numLanes="1" speed="40"/>',
        ]
        routes += [f'  <route id="{road}.{k}" edges="{road}.{k} out.{k}"/>' for road in ("main", "ramp")]
    lo, hi = config.cav_accel
    # speedDev 0: a vehicle's speed factor is drawn from a generator all vehicles share
    fixed = 'length="5" speedFactor="1" speedDev="0"'
    cav = f'accel="{hi}" decel="{-lo}" emergencyDecel="{-lo}" sigma="0" minGap="0" {fixed}'
    types = [f'<routes>\n  <vType id="cav" {cav}/>']
    for model in CAR_FOLLOWING_MODELS:
        for gap in GAP_ACCEPTANCE:
            types.append(
                f'  <vType id="{hdv_type(model, gap)}" carFollowModel="{model}" {fixed} jmTimegapMinor="{gap}"'
                f"{EIDM_EXACT if model == 'EIDM' else ''}/>"
            )
    types += [*routes, "</routes>\n"]
    return {
        "nodes.nod.xml": "\n".join([*nodes, "</nodes>\n"]),
        "edges.edg.xml": "\n".join([*edges, "</edges>\n"]),
        "types.rou.xml": "\n".join(types),
    }


def _version() -> str:
    import sumo

    return getattr(sumo, "__version__", "unknown")


def cache_root() -> Path:
    """``$MERGE_RAMP_CACHE`` or ``$XDG_CACHE_HOME/merge-ramp`` (``~/.cache/merge-ramp``)."""
    if os.environ.get("MERGE_RAMP_CACHE"):
        return Path(os.environ["MERGE_RAMP_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "merge-ramp"


def build_network(config: MergeRampConfig, cache: Path | None = None, copies: int = 1) -> Path:
    """The directory of the network of ``copies`` junctions, built with ``netconvert`` if not cached yet."""
    sources = network_sources(config, copies)
    key = hashlib.sha256(
        repr((sorted(sources.items()), NETCONVERT_OPTIONS, _version(), POSTPROCESS_VERSION)).encode()
    ).hexdigest()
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
        _group_by_copy(work / "net.net.xml")
        try:
            work.rename(target)
        except OSError:  # another process built it first: theirs is the same
            shutil.rmtree(work, ignore_errors=True)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    return target


def _group_by_copy(net_file: Path) -> None:
    """Edges written copy by copy, each copy's in netconvert's order (internal edges, then the
    rest by id), so that a copy's lanes sit in the file, and in SUMO's numbering, as one copy's."""
    ET.register_namespace("xsi", "http://www.w3.org/2001/XMLSchema-instance")
    tree = ET.parse(net_file)
    root = tree.getroot()
    children = list(root)
    edges = [e for e in children if e.tag == "edge"]
    first = children.index(edges[0])
    for e in edges:
        root.remove(e)
    for k, e in enumerate(sorted(edges, key=lambda e: _copy(e.get("id")))):  # stable: netconvert's order within a copy
        root.insert(first + k, e)
    tree.write(net_file, encoding="UTF-8", xml_declaration=True)


def measure(directory: Path, libsumo, config: MergeRampConfig, copies: int = 1) -> Network:
    """The :class:`Network` of a loaded simulation: lane lengths read from SUMO itself (the copies
    are translations of one another)."""
    starts, offsets = {}, {}
    for road in ("main", "ramp"):
        lane = f"{road}.0_0"
        via = next(link[4] for link in libsumo.lane.getLinks(lane) if link[0] == "out.0_0")
        length, internal = libsumo.lane.getLength(lane), libsumo.lane.getLength(via)
        internal_edge = libsumo.lane.getEdgeID(via).replace(".0_", ".{k}_")
        starts[road] = {}
        for k in range(copies):
            starts[road].update({f"{road}.{k}": 0.0, internal_edge.format(k=k): length, f"out.{k}": length + internal})
        offsets[road] = length + internal - config.conflict_point
    return Network(directory, offsets, starts)


@functools.cache  # a network directory is named by the hash of its contents: it never changes
def lanes_per_copy(directory: Path) -> int:
    """The lanes of one copy of the junction in the network in ``directory``."""
    root = ET.parse(directory / "net.net.xml").getroot()
    return sum(1 for lane in root.iter("lane") if _copy(lane.get("id")) == 0)


def _copy(sumo_id: str) -> int:
    """The copy an edge or lane id (``main.3``, ``:merge.3_0_0``) belongs to."""
    return int(sumo_id.rsplit(".", 1)[1].split("_")[0])
