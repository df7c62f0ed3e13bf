"""``camera_info_manager``-style calibration URLs.

Supported, as ``camera_info_manager`` resolves them:

* ``file:///absolute/path/camera.yaml``
* ``package://PKG/relative/path.yaml`` (PKG's share directory, via the ament index)
* the substitutions ``${NAME}`` (the camera name) and ``${ROS_HOME}``
  (``$ROS_HOME``, or ``~/.ros`` when unset), e.g.
  ``file://${ROS_HOME}/camera_info/${NAME}.yaml`` (its default location).

An empty URL means "no stored calibration".
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from ..core.errors import ConfigurationError


def ros_home(environ: Mapping[str, str] | None = None) -> Path:
    """``$ROS_HOME``, or ``~/.ros`` when unset (as rcl and camera_info_manager use)."""
    env = os.environ if environ is None else environ
    value = env.get("ROS_HOME", "")
    return Path(value).expanduser() if value else Path("~/.ros").expanduser()


def resolve_calibration_url(
    url: str, camera_name: str = "camera", environ: Mapping[str, str] | None = None
) -> Path | None:
    """The file a calibration URL names, or ``None`` for an empty URL.

    Parameters
    ----------
    url : str
        ``file://...`` or ``package://...`` with optional ``${NAME}``/``${ROS_HOME}``.
    camera_name : str
        Substituted for ``${NAME}``.
    environ : mapping, optional
        Environment to read ``ROS_HOME`` from (default ``os.environ``).

    Raises
    ------
    ConfigurationError
        For an unsupported scheme, an unknown ``${...}`` substitution, a
        relative ``file://`` path, or a ``package://`` URL whose package is not
        installed.
    """
    url = url.strip()
    if not url:
        return None
    text = url.replace("${NAME}", camera_name).replace("${ROS_HOME}", str(ros_home(environ)))
    if "${" in text:
        raise ConfigurationError(f"calibration_url {url!r}: unknown substitution (supported: ${{NAME}}, ${{ROS_HOME}})")
    if text.startswith("file://"):
        path = Path(text[len("file://") :]).expanduser()
        if not path.is_absolute():
            raise ConfigurationError(
                f"calibration_url {url!r}: file:// needs an absolute path, e.g. file:///home/me/camera.yaml"
            )
        return path
    if text.startswith("package://"):
        package, _, relative = text[len("package://") :].partition("/")
        if not package or not relative:
            raise ConfigurationError(f"calibration_url {url!r}: expected package://PACKAGE/path/to/file.yaml")
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

        try:
            share = get_package_share_directory(package)
        except (PackageNotFoundError, LookupError, ValueError) as exc:
            raise ConfigurationError(f"calibration_url {url!r}: package {package!r} not found ({exc})") from None
        return Path(share) / relative
    raise ConfigurationError(
        f"calibration_url {url!r}: unsupported scheme; use file:///path/camera.yaml or package://PKG/path"
    )
