<?xml version="1.0" encoding="UTF-8"?>
<!-- Fast DDS profile of the fleet suite's default, loopback-only mode (set by the launcher via
     FASTRTPS_DEFAULT_PROFILES_FILE unless `mapf-gpt fleet allow-network` is given):
     - the only transport is UDPv4 whitelisted to 127.0.0.1, so discovery and data never
       leave the host. No shared-memory transport: a SIGKILLed participant can leave its SHM
       port behind, and in tests that delayed other agents' messages past the step timeout;
       UDP on loopback does not care who died;
     - a short participant lease, so the simulator notices a killed policy node within
       seconds instead of Fast DDS's default 20 s;
     - a 50 ms writer heartbeat (default 3 s): a sample sent while the other side was still
       completing discovery is repaired at the next heartbeat, which otherwise stalls the
       first step of an episode by seconds. -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>mapf_gpt_loopback_udp</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="mapf_gpt_localhost" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>mapf_gpt_loopback_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
          <discovery_config>
            <leaseDuration>
              <sec>3</sec>
            </leaseDuration>
            <leaseAnnouncement>
              <sec>1</sec>
            </leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
    <data_writer profile_name="mapf_gpt_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod>
          <sec>0</sec>
          <nanosec>50000000</nanosec>
        </heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
