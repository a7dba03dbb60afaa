<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of `seqrank up` without `network` (the default, `local`): every node's
  traffic stays on this host. UDP is bound to the loopback interface and shared memory stays;
  nothing listens on the robot network.

  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST alone is not enough with Jazzy's rmw_fastrtps: it stops
  multicast discovery but the participants still listen for unicast on every interface, so a
  host that lists this one in its ROS_STATIC_PEERS finds the nodes and can command the arm
  (tests/ros/test_multihost.py checks both). The launcher sets FASTRTPS_DEFAULT_PROFILES_FILE to
  this file only when the shell names no profile file of its own.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>seqrank_loopback_udp</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>seqrank_shm</transport_id>
      <type>SHM</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="seqrank_this_host_only" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>seqrank_loopback_udp</transport_id>
        <transport_id>seqrank_shm</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
