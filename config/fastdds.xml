<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS settings of every quadpend node (quadpend_sim.ros.node_support.use_quadpend_dds_profile loads this file
  unless FASTDDS_DEFAULT_PROFILES_FILE or ./DEFAULT_FASTDDS_PROFILES.xml names another; docs/reliability.md).

  A reliable reader delivers in order: a sample it missed (a shared-memory port that overflowed while its process
  waited for a core) holds back every later one until the writer repairs it, and the writer repairs on its next
  heartbeat. Fast DDS's default heartbeat period is 3 s, so a recorder paused for half a second lost everything
  published after the pause when the run stopped within those 3 s. ROS QoS (reliability, history, depth,
  durability) still comes from the node; this sets only the writers' timing.
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <data_writer profile_name="quadpend_writer" is_default_profile="true">
      <times>
        <heartbeat_period>
          <sec>0</sec>
          <nanosec>100000000</nanosec>
        </heartbeat_period>
      </times>
    </data_writer>
  </profiles>
</dds>
