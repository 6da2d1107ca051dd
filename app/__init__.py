"""mi-teleop: motor-imagery BCI experiment runner for multi-day robot teleoperation studies."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("mi-teleop")
except PackageNotFoundError:  # running from a source tree without installing
    __version__ = "0.0.0+src"
