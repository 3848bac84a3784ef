"""Topic names the mocap node publishes that other packages list too (docs/contract.md "Topics").

A light module (no ROS) so that the launcher's graph description can import it.
"""
from __future__ import annotations

from knee_mocap.events import SIDES

__all__ = ['KINETICS_TOPICS', 'KINETICS_TYPES', 'LAB_FRAME', 'SIDES', 'kinetics_topics']

#: per-side kinetics topics: ``KINETICS_TOPICS[name].format(side=...)``
KINETICS_TOPICS: dict[str, str] = {'ground_wrench': '/mocap/{side}/ground_wrench',
                                   'cop': '/mocap/{side}/cop',
                                   'ankle_wrench': '/mocap/{side}/ankle_wrench'}
#: ROS 2 type of each kinetics topic.
KINETICS_TYPES: dict[str, str] = {'ground_wrench': 'geometry_msgs/msg/WrenchStamped',
                                  'cop': 'geometry_msgs/msg/PointStamped',
                                  'ankle_wrench': 'geometry_msgs/msg/WrenchStamped'}
#: frame id of the lab-frame kinetics messages (x walking, y up, z right).
LAB_FRAME = 'lab'


def kinetics_topics() -> dict[str, str]:
    """Every kinetics topic of both sides -> its ROS 2 type."""
    return {topic.format(side=side): KINETICS_TYPES[name]
            for side in SIDES for name, topic in KINETICS_TOPICS.items()}
