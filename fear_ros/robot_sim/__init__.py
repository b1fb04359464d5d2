"""A small 2-D differential-drive robot simulation that stands in for a real robot stack (no rclpy here).

``world``    the room, the obstacles, the robot's kinematics, collisions, ray-cast laser and task reward
``command``  the latest velocity command with its timeout, as a robot base holds it
``wander``   a scripted controller that ignores obstacles (forward, random turns), for observe mode
"""
