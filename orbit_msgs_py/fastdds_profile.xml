<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS defaults of the orbit nodes (orbit_msgs_py.runtime.FASTDDS_PROFILE): reliable
     writers send a heartbeat every 100 ms instead of every 3 s, so that acknowledgements and
     the repair of a lost last sample take about 0.1 s. -->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <publisher profile_name="orbit_default_publisher" is_default_profile="true">
      <times>
        <heartbeatPeriod>
          <sec>0</sec>
          <nanosec>100000000</nanosec>
        </heartbeatPeriod>
      </times>
    </publisher>
  </profiles>
</dds>
