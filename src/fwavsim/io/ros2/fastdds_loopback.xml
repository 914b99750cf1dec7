<?xml version="1.0" encoding="UTF-8" ?>
<!-- A Fast DDS profile for ROS 2 nodes (rmw_fastrtps) that talk to fwavsim's bridge:
     export FASTDDS_DEFAULT_PROFILES_FILE=<this file>. Fast DDS then matches topics by type
     name alone, without asking the bridge for XTypes type information; messages with
     arrays or sequences (Imu, PointCloud2, Odometry) need it (docs/ros2.md). -->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <participant profile_name="fwavsim_bridge_peer" is_default_profile="true">
      <rtps>
        <propertiesPolicy>
          <properties>
            <property>
              <name>fastdds.type_propagation</name>
              <value>disabled</value>
            </property>
          </properties>
        </propertiesPolicy>
      </rtps>
    </participant>
  </profiles>
</dds>
