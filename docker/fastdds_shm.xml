<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile for camera images larger than 84x84 (see docs/deploy.md): a 16 MB
  shared-memory segment instead of the default 0.5 MB, plus UDPv4 for peers on other hosts,
  and the orbit nodes' 100 ms heartbeat of reliable writers (orbit_msgs_py/fastdds_profile.xml),
  which a profile file of one's own replaces.
  Jazzy (Fast DDS 2.14) reads it from FASTRTPS_DEFAULT_PROFILES_FILE; Fast DDS 3
  (Kilted and later) from FASTDDS_DEFAULT_PROFILES_FILE.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>orbit_shm</transport_id>
      <type>SHM</type>
      <segment_size>16777216</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>orbit_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="orbit_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>orbit_shm</transport_id>
        <transport_id>orbit_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
  <publisher profile_name="orbit_default_publisher" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>100000000</nanosec>
      </heartbeatPeriod>
    </times>
  </publisher>
</profiles>
