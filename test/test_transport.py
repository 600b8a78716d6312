"""Tests of the Fast DDS transport profile handling and the QoS helpers."""

import xml.etree.ElementTree as ET

import pytest

from sparse_enhance.errors import ConfigError
from sparse_enhance.ros.transport import (apply_transport_profile, PROFILES_ENV, transport_env,
                                          transport_profile_path)

_NS = {'f': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}


def test_shipped_profile_has_large_shm_segment_and_udp():
    root = ET.parse(transport_profile_path()).getroot()
    shm = [d for d in root.iterfind('.//f:transport_descriptor', _NS)
           if d.findtext('f:type', namespaces=_NS) == 'SHM']
    assert len(shm) == 1
    # One 1242x375 rgb8 image is 1.4 MB (the 1240x372 SR output too): room for several.
    assert int(shm[0].findtext('f:segment_size', namespaces=_NS)) >= 8 * 1242 * 375 * 3
    types = {d.findtext('f:type', namespaces=_NS)
             for d in root.iterfind('.//f:transport_descriptor', _NS)}
    assert types == {'SHM', 'UDPv4'}
    participant = root.find('.//f:participant', _NS)
    assert participant.get('is_default_profile') == 'true'
    assert participant.findtext('.//f:useBuiltinTransports', namespaces=_NS) == 'false'


def test_transport_env_sets_and_removes_ours():
    env = transport_env({'PATH': '/bin'})
    assert env[PROFILES_ENV] == str(transport_profile_path())
    assert env['PATH'] == '/bin'
    assert PROFILES_ENV not in transport_env(env, enabled=False)


def test_user_profile_is_kept(tmp_path):
    mine = tmp_path / 'mine.xml'
    mine.write_text('<dds/>')
    env = {PROFILES_ENV: str(mine)}
    assert apply_transport_profile(env) == mine
    assert env[PROFILES_ENV] == str(mine)
    assert transport_env(env, enabled=False)[PROFILES_ENV] == str(mine)


def test_qos_from_xml_warns(monkeypatch):
    # The logger's call itself (caplog depends on the logging set-up earlier tests leave).
    from sparse_enhance.ros import transport
    warned = []
    monkeypatch.setattr(transport._LOG, 'warning', lambda msg, *a: warned.append(msg % a))
    env = {'RMW_FASTRTPS_USE_QOS_FROM_XML': '1'}
    apply_transport_profile(env)
    assert len(warned) == 1 and 'ignore the ROS QoS' in warned[0]


@pytest.mark.parametrize('name, reliable', [
    ('sensor_data', False), ('reliable', True), ('best_effort', False)])
def test_qos_from_string(name, reliable):
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    from sparse_enhance.ros.rosutil import qos_from_string
    qos = qos_from_string(name, depth=3)
    assert qos.depth == 3
    assert qos.durability == DurabilityPolicy.VOLATILE
    assert (qos.reliability == ReliabilityPolicy.RELIABLE) == reliable


@pytest.mark.parametrize('name, depth, match', [('fast', 1, 'unknown QoS'), ('reliable', 0,
                                                                             'depth')])
def test_qos_from_string_rejects(name, depth, match):
    from sparse_enhance.ros.rosutil import qos_from_string
    with pytest.raises(ConfigError, match=match):
        qos_from_string(name, depth)


def test_latched_qos():
    from rclpy.qos import DurabilityPolicy

    from sparse_enhance.ros.rosutil import latched_qos
    assert latched_qos().durability == DurabilityPolicy.TRANSIENT_LOCAL
