"""The Fast DDS transport profile that lets camera-sized images cross processes quickly.

Fast DDS reads ``FASTRTPS_DEFAULT_PROFILES_FILE`` once per process, when the first participant
(rclpy context) is created, so the variable must be in the environment before ``rclpy.init``.
The tools set it for the processes they start and, through :func:`apply_transport_profile`,
for themselves. A profile the user already chose is never replaced. No ROS imports here.
"""

import logging
import os
from pathlib import Path
from typing import Mapping, MutableMapping

from sparse_enhance.errors import ConfigError

PROFILE_FILE_NAME = 'fastdds_transport.xml'
PROFILES_ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'
# When '1', rmw_fastrtps takes QoS from the XML and ignores the ROS QoS (and so our image_qos
# parameter and QoS overrides): never set it, and warn when the user did.
QOS_FROM_XML_ENV = 'RMW_FASTRTPS_USE_QOS_FROM_XML'

_LOG = logging.getLogger(__name__)


def transport_profile_path() -> Path:
    """Return the shipped Fast DDS XML profile (source tree first, then the ament share dir).

    Returns:
        Absolute path of config/fastdds_transport.xml.

    Raises:
        ConfigError: If neither the source tree nor an installed share folder has it.
    """
    candidates = [Path(__file__).resolve().parents[2] / 'config' / PROFILE_FILE_NAME]
    try:
        from ament_index_python.packages import get_package_share_directory
        candidates.append(
            Path(get_package_share_directory('sparse_enhance')) / 'config' / PROFILE_FILE_NAME)
    except Exception:  # noqa: B902 - not installed as an ament package: source tree only
        pass
    for path in candidates:
        if path.is_file():
            return path
    raise ConfigError(f'Fast DDS transport profile {PROFILE_FILE_NAME} not found in '
                      + ', '.join(str(p.parent) for p in candidates))


def transport_env(env: 'Mapping[str, str] | None' = None, *,
                  profile: 'Path | str | None' = None, enabled: bool = True) -> dict[str, str]:
    """Return a copy of an environment with the transport profile set, for a child process.

    Args:
        env: The environment to start from (default os.environ).
        profile: XML profile to use (default the shipped one).
        enabled: False removes a profile set by this package (for with/without measurements);
            a profile the user set to another file is kept either way.

    Returns:
        The new environment mapping.

    Raises:
        ConfigError: If the shipped profile cannot be found.
    """
    out = dict(os.environ if env is None else env)
    apply_transport_profile(out, profile=profile, enabled=enabled)
    return out


def apply_transport_profile(environ: 'MutableMapping[str, str] | None' = None, *,
                            profile: 'Path | str | None' = None,
                            enabled: bool = True) -> 'Path | None':
    """Set FASTRTPS_DEFAULT_PROFILES_FILE in an environment unless the user already chose one.

    Call it before ``rclpy.init`` of the process whose environment it is.

    Args:
        environ: Environment to edit in place (default os.environ).
        profile: XML profile to use (default the shipped one).
        enabled: False removes the variable when it names the shipped profile.

    Returns:
        The profile now in effect, or None when none is.

    Raises:
        ConfigError: If the shipped profile cannot be found.
    """
    environ = os.environ if environ is None else environ
    ours = Path(profile) if profile is not None else transport_profile_path()
    current = environ.get(PROFILES_ENV)
    if environ.get(QOS_FROM_XML_ENV, '0') not in ('', '0'):
        _LOG.warning('%s is set: Fast DDS will ignore the ROS QoS (image_qos, qos_overrides)',
                     QOS_FROM_XML_ENV)
    if current and Path(current).resolve() != ours.resolve():
        return Path(current)
    if not enabled:
        environ.pop(PROFILES_ENV, None)
        return None
    environ[PROFILES_ENV] = str(ours)
    return ours
