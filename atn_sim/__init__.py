"""The built-in driving world: procedural tracks, a camera + segmentation renderer, a kinematic
car, human-like demonstrator drivers, writers of the Udacity and Comma source formats, and the
closed-loop runner that counts failures per 10 km. Imports only numpy, OpenCV and h5py (and the
ground-floor `schemas`, which imports nothing); the writers of files also use
`atn_data.safe_write`, the project's one atomic-write path (standard library only)."""

from atn_sim.camera import Camera
from atn_sim.closed_loop import ClosedLoopResult, run_closed_loop
from atn_sim.driver import STYLES, Demonstrator, DriverStyle
from atn_sim.simulation import CAMERAS, SimState, Simulation
from atn_sim.track import KINDS, Track, make_track

__all__ = [
    "CAMERAS",
    "KINDS",
    "STYLES",
    "Camera",
    "ClosedLoopResult",
    "Demonstrator",
    "DriverStyle",
    "SimState",
    "Simulation",
    "Track",
    "make_track",
    "run_closed_loop",
]
