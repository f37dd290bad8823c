"""Pure-numpy control core (no I/O): frame geometry, attitude rotations, mixer and the
NDI law. The names below are the public API; modules hold the details."""

from gcs.controller.frames import FrameGeometry as FrameGeometry
from gcs.controller.frames import geometry as geometry
from gcs.controller.mixer import check_model as check_model
from gcs.controller.ndi import NdiController as NdiController
from gcs.controller.ndi import NdiGains as NdiGains
from gcs.controller.ndi import NdiOutput as NdiOutput
from gcs.controller.ndi import Setpoint as Setpoint
from gcs.controller.rotations import euler_from_quaternion as euler_from_quaternion
from gcs.controller.rotations import quaternion_from_euler as quaternion_from_euler
from gcs.controller.rotations import rotation_from_quaternion as rotation_from_quaternion
