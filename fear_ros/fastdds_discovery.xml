<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS participant defaults for fear_ros processes (fear_ros/ros_domain.py points
  FASTRTPS_DEFAULT_PROFILES_FILE here unless you set a profiles file yourself).

  One change from Fast DDS's defaults: a participant announces itself every 0.5 s instead of every 3 s.
  Participants that start at the same moment (fear-ros launch starts every node at once) often miss each
  other's first announcements, and each then waited for the other's next periodic one: 2-3 s before a
  node saw its peers, or a probe or recorder saw the nodes. With 0.5 s that wait is at most 0.5 s. Every
  other setting, and what ROS_AUTOMATIC_DISCOVERY_RANGE / ROS_STATIC_PEERS configure, stays as rmw_fastrtps
  sets it.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="fear_ros_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseAnnouncement>
            <sec>0</sec>
            <nanosec>500000000</nanosec>
          </leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
