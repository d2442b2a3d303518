<?xml version="1.0" encoding="UTF-8" ?>
<!-- The testbed's default DDS transport: loopback UDP and shared memory only. Nothing binds or
     sends on any other interface. Multi-host use is an explicit opt-in (README). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>ncs_udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>ncs_shm</transport_id>
      <type>SHM</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="ncs_localhost" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>ncs_udp_loopback</transport_id>
        <transport_id>ncs_shm</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
