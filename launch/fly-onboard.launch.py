"""``ros2 launch orbit fly-onboard.launch.py``: the nodes of profile fly-onboard.

Sim (MAVROS input, commanded camera yaw) + policy + tracker + bridge (mavros, yaw from the
tracker), realtime.

GENERATED from orbit_cli/profiles/fly-onboard.yaml by `python -m orbit_cli.launch_files`: do not
edit (tests/test_launch_files.py fails when this file and the profile differ).
"""

from launch import LaunchDescription
from launch.actions import Shutdown
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    """The nodes of profile 'fly-onboard'; any node's exit ends the launch."""
    return LaunchDescription([
        Node(
            package='orbit',
            executable='orbit-sim',
            name='orbit_sim',
            parameters=[{
                'mode': 'realtime',
                'cmd_input': 'mavros',
                'camera_yaw': 'command',
                'wait_for_subscribers': 2,
                'wait_for_command': True,
            }],
            output='screen',
            on_exit=Shutdown(reason='sim exited'),
        ),
        Node(
            package='orbit',
            executable='orbit-policy',
            name='orbit_policy',
            parameters=[{
                'checkpoint': '',
                'cmd_vel_topic': 'cmd_vel',
                'use_sim_time': True,
            }],
            output='screen',
            on_exit=Shutdown(reason='policy exited'),
        ),
        Node(
            package='orbit',
            executable='orbit-tracker',
            name='orbit_tracker',
            parameters=[{
                'use_sim_time': True,
            }],
            output='screen',
            on_exit=Shutdown(reason='tracker exited'),
        ),
        Node(
            package='orbit',
            executable='orbit-bridge',
            name='orbit_bridge',
            parameters=[{
                'output': 'mavros',
                'yaw_source': 'tracker',
                'command_timeout': 0.45,
                'use_sim_time': True,
            }],
            output='screen',
            on_exit=Shutdown(reason='bridge exited'),
        ),
    ])
