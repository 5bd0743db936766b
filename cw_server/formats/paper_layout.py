"""A collected dataset in the layout the paper's public training code reads.

The paper's loader (`world_model_tf/dataset.py` of its repository) opens a zarr group with
`meta/episode_ends` and one array per key under `data/`. Our collector writes the same
group shape (`cw_server.data.dataset`) but other contents: `data/state` is the simulator's
full state vector, the low-dimensional keys the loader uses by default are missing, tactile
RGB is named `tactile_rgb_*` and the force field is in newtons. `export_paper_layout` maps a
collected dataset onto the paper's contract, one episode at a time:

    data/action                      float32 (N, 6|7)    as collected
    data/state                       float32 (N, 7)      end-effector pose x, y, z, qx, qy, qz, qw (world)
    data/ee_pos, data/ee_quat        float32 (N, 3), (N, 4)  the same pose, split
    data/plug_pos, data/plug_quat    float32 (N, 3), (N, 4)  the manipulated object (`COUNTERPARTS`)
    data/socket_pos_gt               float32 (N, 3)      its counterpart's position (`COUNTERPARTS`)
    data/sim_state                   float64 (N, S)      our full simulator state (the collector's `state`)
    data/front, data/wrist           uint8 (N, 256, 256, 3)
    data/pointcloud                  float32 (N, 1024, 6)
    data/tactile_force_field_<f>     float32 (N, 10, 14, 3)  [normal, shear x, shear y], TacSL's units
    data/tactile_depth_<f>           float32 (N, 320, 240)   gel indentation, metres
    data/<f>_tactile_camera_taxim    uint8 (N, 320, 240, 3)  our `tactile_rgb_<f>`
    meta/episode_ends                int64 (E,)

(only the observations the dataset recorded). The root's attributes name the format, the
task, what `plug_*` and `socket_pos_gt` are for it, each key's units and the source.

Units. TacSL (IsaacGymEnvs `tacsl_sensors.py`) computes a taxel's normal force as
`tactile_kn * depth` with `tactile_kn = 1.` and the penetration depth in metres, and its
shear as `-min(tactile_kt * |v_t|, tactile_mu * f_n)` (`kt = 0.1`, `mu = 2`): a 2 mm
indentation reads 0.002, which is why the paper's loader divides the field by 0.002. Our
field is in newtons and sums, per pad, to the force PyBullet's solver applied
(`cw_server.sim.tactile.force_field`). Our gel indents by `push_max_depth` at
`push_max_force` over its whole sensing area (`GelSpec`: 2 mm at 100 N, TACTO's law), i.e.
each of its 10 x 14 taxels is a spring of 100 N / 140 / 2 mm = 357 N/m; dividing by that
stiffness and multiplying by TacSL's k_n = 1 N/m turns our newtons into TacSL's units, so
the field is written as newtons x `TACSL_UNITS_PER_NEWTON` (2.8e-3, recorded in the
attributes; divide by it to get newtons back). A plain insertion_usb grasp (0.43 N on a
taxel) reads 1.2e-3, 0.6 after the paper's scaling. The factor is exact for a contact that
presses the whole pad evenly; a smaller contact puts more force on each taxel than on a
TacSL pad, whose taxels read their own indentation. It also keeps values far below 1.5,
where the paper's loader would take the field for 0-255 pixels and divide it by 255 first.
Depth is already TacSL's (gel indentation in metres) and images stay uint8 0-255, which the
paper's loader divides by 255 itself.
"""
from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cw_client.shared.modalities import FINGERS, FORCE_FIELD, MODALITY_SPECS, tactile_rgb_key
from cw_server.data.dataset import ACTION, STATE, ArraySpec, Dataset, DatasetError, DatasetWriter
from cw_server.env import ContactWorldEnv, make_env
from cw_server.formats.staging import staged_output
from cw_server.sim.state import SimState
from cw_server.sim.tactile.sensor import DEFAULT_GEL

PAPER_FORMAT = "contactworld-paper-layout"
PAPER_FORMAT_VERSION = 1
COLLECTED_FORMAT = "contactworld-pybullet-demos"  # the collector's manifest format (cw_server.data.collector)
COLLECTED_VERSIONS = (1,)

POSE = "state"  # the paper's name for the 7-D end-effector pose
SIM_STATE = "sim_state"  # where our full simulator state goes
EE_POS, EE_QUAT = "ee_pos", "ee_quat"
PLUG_POS, PLUG_QUAT = "plug_pos", "plug_quat"
SOCKET_POS = "socket_pos_gt"
LOW_DIM_KEYS = (EE_POS, EE_QUAT, PLUG_POS, PLUG_QUAT, SOCKET_POS)  # the paper loader's defaults
POSE_NAMES = ("x", "y", "z", "qx", "qy", "qz", "qw")

# Our tactile RGB keys -> the paper's; every other observation keeps its name.
PAPER_NAMES = {tactile_rgb_key(finger): f"{finger}_tactile_camera_taxim" for finger in FINGERS}
TACSL_UNITS_PER_NEWTON = (DEFAULT_GEL.push_max_depth / DEFAULT_GEL.push_max_force
                          * DEFAULT_GEL.taxel_shape[0] * DEFAULT_GEL.taxel_shape[1])
UNITS = {
    ACTION: "normalised relative pose command (translation x 0.01 m, rotation x 0.05 rad per unit; gripper last)",
    POSE: "m and unit quaternion xyzw, world frame",
    EE_POS: "m, world frame", EE_QUAT: "unit quaternion xyzw, world frame",
    PLUG_POS: "m, world frame", PLUG_QUAT: "unit quaternion xyzw, world frame", SOCKET_POS: "m, world frame",
    SIM_STATE: "cw_server.sim.state.SimState.to_vector() (fields in the attribute sim_state_fields)",
    "rgb": "uint8 0-255", "depth": "m of gel indentation", "pointcloud": "xyz m (world) + rgb 0-1",
    FORCE_FIELD: f"TacSL units (N at k_n = 1 N/m, i.e. m of equivalent indentation) = newtons x "
                 f"{TACSL_UNITS_PER_NEWTON:g}; [normal, shear x, shear y] in the gel's frame",
}


class MappingError(DatasetError):
    """A dataset that cannot be put into another layout; the message names the key and the task."""

    def __init__(self, path: Path, task: str | None, key: str, problem: str) -> None:
        self.key, self.task = key, task
        super().__init__(f"{path}: cannot map {key} (task {task or 'unknown'}): {problem}")


@dataclass(frozen=True)
class Counterpart:
    """What a task's `plug_*` and `socket_pos_gt` hold: the manipulated object (the success
    criterion's object) and the static body it goes into, comes out of or is sorted to;
    `scene_body` is the `TaskScene` attribute holding that body's id, whose base position
    is `socket_pos_gt`."""

    plug: str
    socket: str
    scene_body: str


def _insertion(plug: str, socket: str) -> Counterpart:
    return Counterpart(plug, f"{socket}: base centre under its hole(s), on the table top", "socket")


def _disassembly(part: str) -> Counterpart:
    return Counterpart(part, "the fixture it is pulled out of: base centre on the table top", "socket")


def _screwing(part: str, base: str) -> Counterpart:
    return Counterpart(part, f"{base}: the fixed base of the thread, centre on the table top", "body")


_SORTING = Counterpart("the cube", "the designated (green) bin: centre of its floor on the table top", "bin")
COUNTERPARTS: dict[str, Counterpart] = {
    "insertion_usb": _insertion("the USB-A plug", "the USB receptacle"),
    "insertion_peg": _insertion("the square peg", "the square-hole block"),
    "insertion_power": _insertion("the two-blade mains plug", "the mains socket"),
    "disassembly_barbed_spike": _disassembly("the barbed spike"),
    "disassembly_barbed_flat": _disassembly("the barbed flat part"),
    "disassembly_lidded_loose": _disassembly("the lid"),
    "screwing_bulb": _screwing("the bulb", "the lamp socket"),
    "screwing_nut": _screwing("the nut", "the bolt"),
    "screwing_valve": _screwing("the valve handle", "the valve pedestal"),
    "exploration_search": Counterpart("the hidden block", "the cover: centre of its footprint on the table top",
                                      "cover"),
    "exploration_sorting_normal": _SORTING,
    "exploration_sorting_dim": _SORTING,
}


def paper_key(key: str) -> str:
    """The paper's name of one of our observation keys."""
    return PAPER_NAMES.get(key, key)


def paper_units(key: str) -> str:
    """The units written for one of our observation keys (the `UNITS` of its kind)."""
    return UNITS[MODALITY_SPECS[key].kind]


def _frame_width(array: Any) -> int:
    """Values per frame of a 2-D data array (a zarr array, typed loosely by its reader)."""
    return int(array.shape[1])


class PaperMapping:
    """A collected dataset read episode by episode in the paper's keys and units.

    Checks the dataset up front (a manifest naming a known task, `action` and a `state`
    vector of that task's layout, a counterpart for `socket_pos_gt`, no data key without a
    mapping) and raises `MappingError` naming the key and the task otherwise. Holds one
    environment of the task, to read each episode's counterpart position from its state;
    use it as a context manager to close it."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.source = Dataset(self.path)
        manifest = self.source.manifest
        if manifest is None:
            raise MappingError(self.path, None, "manifest.json",
                               "the dataset has no manifest, so its task is unknown (was it written by "
                               "`cw-server collect`? a folder already in the paper's layout needs no export)")
        self.manifest = manifest
        self.task: str = manifest.get("task", "")
        if manifest.get("format") != COLLECTED_FORMAT or manifest.get("format_version") not in COLLECTED_VERSIONS:
            raise MappingError(self.path, self.task or None, "manifest.json",
                               f"format {manifest.get('format')!r} version {manifest.get('format_version')!r}; "
                               f"this exporter reads {COLLECTED_FORMAT} versions {list(COLLECTED_VERSIONS)}")
        if self.task not in COUNTERPARTS:
            raise MappingError(self.path, self.task, SOCKET_POS,
                               f"no counterpart object is declared for this task (known: {sorted(COUNTERPARTS)})")
        self.counterpart = COUNTERPARTS[self.task]
        for key in (ACTION, STATE):
            if key not in self.source.keys:
                raise MappingError(self.path, self.task, f"data/{key}",
                                   f"missing; the dataset holds {list(self.source.keys)}")
        unmapped = [k for k in self.source.keys if k not in (ACTION, STATE) and k not in MODALITY_SPECS]
        if unmapped:
            raise MappingError(self.path, self.task, f"data/{unmapped[0]}",
                               f"no mapping for this key (known observations: {sorted(MODALITY_SPECS)})")
        self.observations = tuple(k for k in self.source.keys if k in MODALITY_SPECS)
        self.env: ContactWorldEnv = make_env(self.task)
        self._template = self.env.get_state()
        self.state_dim = _frame_width(self.source.data[STATE])
        self._check_state_width(self.state_dim)
        self.action_dim = _frame_width(self.source.data[ACTION])

    def _check_state_width(self, width: int) -> None:
        current = self._template.to_vector().size
        legacy = self._template.to_vector(legacy=True).size
        if width not in (current, legacy):
            hint = " (7 values: is this already the paper's layout?)" if width == len(POSE_NAMES) else ""
            raise MappingError(self.path, self.task, f"data/{STATE}",
                               f"{width} values per frame, but a state vector of this task has {current} "
                               f"(or {legacy} in the layout before {sorted(SimState.ADDED_FIELDS)}){hint}")

    def __enter__(self) -> PaperMapping:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.env.close()

    @property
    def num_episodes(self) -> int:
        return self.source.num_episodes

    def specs(self) -> dict[str, ArraySpec]:
        """The paper-layout arrays this dataset maps to: shape and dtype per frame."""
        f32 = np.dtype(np.float32)
        specs = {ACTION: ArraySpec((self.action_dim,), f32), POSE: ArraySpec((len(POSE_NAMES),), f32),
                 EE_POS: ArraySpec((3,), f32), EE_QUAT: ArraySpec((4,), f32),
                 PLUG_POS: ArraySpec((3,), f32), PLUG_QUAT: ArraySpec((4,), f32),
                 SOCKET_POS: ArraySpec((3,), f32), SIM_STATE: ArraySpec((self.state_dim,), np.dtype(np.float64))}
        for key in self.observations:
            spec = MODALITY_SPECS[key]
            specs[paper_key(key)] = ArraySpec(tuple(spec.shape), np.dtype(spec.dtype))
        return specs

    def units(self) -> dict[str, str]:
        """Units of every paper-layout array."""
        units = {key: UNITS[key] for key in (ACTION, POSE, *LOW_DIM_KEYS, SIM_STATE)}
        units.update({paper_key(key): paper_units(key) for key in self.observations})
        return units

    def socket_position(self, states: np.ndarray, episode: int) -> np.ndarray:
        """(3,) position of the counterpart over an episode: restored from its first and last
        state, which must agree (every counterpart is a static body)."""
        positions = []
        for vector in (states[0], states[-1]):
            self.env.set_state(SimState.from_vector(vector, self._template))
            body = getattr(self.env.scene, self.counterpart.scene_body)
            positions.append(np.array(self.env.world.client.getBasePositionAndOrientation(body)[0]))
        if not np.allclose(positions[0], positions[1], atol=1e-9):
            raise MappingError(self.path, self.task, SOCKET_POS,
                               f"the counterpart moved during episode {episode} "
                               f"({positions[0].tolist()} -> {positions[1].tolist()}); only a static body fits")
        return positions[0]

    def episode(self, index: int) -> dict[str, np.ndarray]:
        """One episode in the paper's keys, dtypes and units, {key: (T, ...)}."""
        try:
            native = self.source.episode(index)
        except (OSError, RuntimeError, ValueError) as error:  # a truncated or corrupt chunk file
            raise DatasetError(f"{self.path}: episode {index} of task {self.task} cannot be read "
                               f"({type(error).__name__}: {error})") from error
        states = native[STATE]
        poses = np.array([SimState.derived_poses(vector) for vector in states])  # (T, 2, 7): object, ee
        ee, plug = poses[:, 1], poses[:, 0]
        socket = self.socket_position(states, index)
        frames = {ACTION: native[ACTION].astype(np.float32), POSE: ee.astype(np.float32),
                  EE_POS: ee[:, :3].astype(np.float32), EE_QUAT: ee[:, 3:].astype(np.float32),
                  PLUG_POS: plug[:, :3].astype(np.float32), PLUG_QUAT: plug[:, 3:].astype(np.float32),
                  SOCKET_POS: np.broadcast_to(socket.astype(np.float32), (len(states), 3)),
                  SIM_STATE: states}
        for key in self.observations:
            values = native[key]
            if MODALITY_SPECS[key].kind == FORCE_FIELD:
                values = (values * TACSL_UNITS_PER_NEWTON).astype(np.float32)
            frames[paper_key(key)] = values
        return frames

    def episodes(self) -> Iterator[dict[str, np.ndarray]]:
        for index in range(self.num_episodes):
            yield self.episode(index)

    def attributes(self) -> dict:
        """What the written dataset says about itself (the root's zarr attributes)."""
        m = self.manifest
        return {
            "format": PAPER_FORMAT, "format_version": PAPER_FORMAT_VERSION, "task": self.task,
            "plug": self.counterpart.plug, "socket_pos_gt": self.counterpart.socket,
            "state": "end-effector (grasp target) pose " + ", ".join(POSE_NAMES) + ", world frame",
            "units": self.units(),
            "tactile_force_field_tacsl_units_per_newton": TACSL_UNITS_PER_NEWTON,
            "renamed": {paper_key(k): k for k in self.observations if paper_key(k) != k} | {SIM_STATE: STATE},
            "sim_state_fields": m.get("state_fields"),
            "source": {"path": str(self.path.absolute()), "format": m.get("format"),
                       "format_version": m.get("format_version"), "split": m.get("split"), "noise": m.get("noise"),
                       "episode_seeds": m.get("episode_seeds"), "software": m.get("software"),
                       "benchmark_version": m.get("benchmark_version")},
        }


@dataclass(frozen=True)
class ExportResult:
    path: Path
    episodes: int
    frames: int


ProgressCallback = Callable[[int, int], None]  # (episodes done, episodes in all)


def export_paper_layout(source: str | Path, out: str | Path,
                        progress: ProgressCallback | None = None) -> ExportResult:
    """Write the collected dataset at `source` into a new folder `out` in the paper's layout,
    one episode at a time (memory stays within one episode); `out` appears only complete."""
    with PaperMapping(source) as mapping, staged_output(Path(out)) as staging:
        writer = DatasetWriter(staging, mapping.specs())
        units = mapping.units()
        for key, array in writer.arrays.items():
            array.attrs["units"] = units[key]
        writer.root.attrs.update(mapping.attributes())
        frames = 0
        for index, episode in enumerate(mapping.episodes()):
            frames = writer.append_episode(episode)
            if progress is not None:
                progress(index + 1, mapping.num_episodes)
        return ExportResult(Path(out), mapping.num_episodes, frames)
