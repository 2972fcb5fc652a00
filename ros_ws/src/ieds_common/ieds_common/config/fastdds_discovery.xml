<?xml version="1.0" encoding="UTF-8"?>
<!-- The Fast DDS participant defaults of every ROS process the suite starts (ieds_common.environment
     points FASTRTPS_DEFAULT_PROFILES_FILE here unless the user set a profiles file). Only the
     discovery announcements differ from Fast DDS's defaults: with ROS_AUTOMATIC_DISCOVERY_RANGE=
     LOCALHOST a participant that starts after another one is found only at that one's next periodic
     announcement (Fast DDS default every 3 s), so a node's services were found 0.5-2.9 s after it
     was up (docs/ros.md, "Before the first step"); every 0.25 s it is found within 0.25 s. -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="ieds_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseAnnouncement><sec>0</sec><nanosec>250000000</nanosec></leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
