<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile of the test process only (test/conftest.py; nodes under test run without it).

  A test waits for its readers to acknowledge what it published (ros_utils.RosHarness.
  wait_delivered) before it publishes more or looks for the effect. A reliable keep-last writer
  of depth > 1 piggybacks no heartbeat on its data, so the reader acknowledges at the writer's
  next periodic heartbeat: 3 s by Fast DDS's default, 3 s per message waited for. 20 ms here.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <publisher profile_name="coadapt_test_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>20000000</nanosec>
      </heartbeatPeriod>
    </times>
  </publisher>
</profiles>
