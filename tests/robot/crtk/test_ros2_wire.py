"""What crtk-ros2 puts on the wire without a ROS 2 crtk_msgs: the std_msgs stand-ins, QoS."""

from __future__ import annotations

import pytest

from cosurg.robot.crtk.ros2 import _from_stand_in, _stand_in, _topic_qos


def test_operating_state_stand_in_text():
    text = _stand_in("state", 1765879200.125, ("ENABLED", True, False))
    assert text == "ENABLED 1 0 1765879200.125"
    assert _from_stand_in("state", text, now=0.0) == (1765879200.125, "ENABLED", True, False)
    assert _from_stand_in("state", "FAULT 0 1 12.5", now=0.0) == (12.5, "FAULT", False, True)


def test_state_command_stand_in_is_the_word_stamped_on_arrival():
    assert _stand_in("string", 3.0, ("home",)) == "home"
    assert _from_stand_in("string", "home", now=42.0) == (42.0, "home")


@pytest.mark.parametrize(
    ("topic", "qos"),
    [
        ("/PSM1/measured_cp", "stream"),
        ("/PSM1/setpoint_js", "stream"),
        ("/PSM1/servo_cp", "stream"),
        ("/PSM1/jaw/servo_jp", "reliable"),
        ("/PSM1/move_jp", "reliable"),
        ("/PSM1/jaw/move_jp", "reliable"),
        ("/PSM1/operating_state", "latched"),
        ("/PSM1/state_command", "latched"),
    ],
)
def test_streaming_topics_are_best_effort_commands_that_must_arrive_are_not(topic, qos):
    assert _topic_qos(topic) == qos
