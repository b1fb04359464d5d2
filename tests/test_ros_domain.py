"""Which DDS settings a fear_ros process starts with (fear_ros.ros_domain), and the user's own winning."""

from __future__ import annotations

import xml.etree.ElementTree as ElementTree

import pytest

from fear_ros.ros_domain import DEFAULT_DOMAIN_ID, FASTDDS_PROFILE, apply_training_defaults, isolate_this_process

PROFILES = "FASTRTPS_DEFAULT_PROFILES_FILE"


def test_training_defaults_fill_in_what_the_user_left_unset():
    environ: dict[str, str] = {}
    apply_training_defaults(environ)
    assert environ == {
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "ROS_DOMAIN_ID": str(DEFAULT_DOMAIN_ID),
        PROFILES: str(FASTDDS_PROFILE),
    }


@pytest.mark.parametrize(
    "users",
    [
        {"FASTRTPS_DEFAULT_PROFILES_FILE": "/etc/my_fastdds.xml"},
        {"FASTDDS_DEFAULT_PROFILES_FILE": "/etc/my_fastdds.xml"},  # Fast DDS 3's name
        {"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"},
    ],
    ids=["fastrtps profiles file", "fastdds profiles file", "another middleware"],
)
def test_a_profiles_file_or_middleware_of_the_users_is_left_alone(users):
    environ = {"ROS_DOMAIN_ID": "5", "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", **users}
    apply_training_defaults(environ)
    assert environ == {"ROS_DOMAIN_ID": "5", "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", **users}


def test_isolated_processes_announce_fast_too(monkeypatch):
    """Tests and benchmarks (isolate_this_process) get the same profile as training runs."""
    environ = {"ROS_LOCALHOST_ONLY": "1"}
    monkeypatch.setattr("fear_ros.ros_domain.claim_private_domain_id", lambda: 42)
    assert isolate_this_process(environ) == 42
    assert environ[PROFILES] == str(FASTDDS_PROFILE) and "ROS_LOCALHOST_ONLY" not in environ


def test_the_profile_is_a_default_participant_profile_announcing_every_half_second():
    """Fast DDS applies a profile only when it parses and is marked default; this one changes one period."""
    namespace = {"dds": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    root = ElementTree.parse(FASTDDS_PROFILE).getroot()
    (participant,) = root.findall("dds:participant", namespace)
    assert participant.get("is_default_profile") == "true"
    discovery = participant.find("dds:rtps/dds:builtin/dds:discovery_config", namespace)
    assert [child.tag.split("}")[1] for child in discovery] == ["leaseAnnouncement"]
    period = discovery.find("dds:leaseAnnouncement", namespace)
    seconds = int(period.find("dds:sec", namespace).text) + int(period.find("dds:nanosec", namespace).text) / 1e9
    assert seconds == 0.5
