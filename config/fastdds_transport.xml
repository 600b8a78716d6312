<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS (2.14, the rmw_fastrtps_cpp of the Jazzy wheels) transport profile for sparse_enhance.
  The default shared-memory segment (512 KiB) cannot hold one 1242x375 rgb8 Image (1.4 MB), so
  every camera frame falls back to fragmented UDP on loopback (~13 ms per cross-process hop).
  A 32 MiB segment holds about twenty such frames (the 4x SR output of a 310x93 input is
  1240x372, the same size), so images cross processes through shared memory. UDPv4 stays for discovery and for
  peers on other hosts. Only transports are set here: QoS comes from the ROS side, because
  RMW_FASTRTPS_USE_QOS_FROM_XML stays unset (see docs/transport.md).
  Loaded with FASTRTPS_DEFAULT_PROFILES_FILE=<this file> before the process creates its context.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>sparse_enhance_shm</transport_id>
        <type>SHM</type>
        <segment_size>33554432</segment_size>
        <maxMessageSize>33554432</maxMessageSize>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>sparse_enhance_udp</transport_id>
        <type>UDPv4</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="sparse_enhance_participant" is_default_profile="true">
      <rtps>
        <useBuiltinTransports>false</useBuiltinTransports>
        <userTransports>
          <transport_id>sparse_enhance_shm</transport_id>
          <transport_id>sparse_enhance_udp</transport_id>
        </userTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
