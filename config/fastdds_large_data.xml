<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for camera images above 0.5 MB (1280x720 mono8 is 0.9 MB, 1920x1080 rgb8 6.2 MB).

  Fast DDS's default shared-memory transport gives each participant (process) a 512 KB
  segment. A larger sample does not fit: best effort, many of them are dropped (9-90 % of a
  30 Hz 720p stream here, depending on load); reliable, they and every later sample of the
  same writer wait for a resend, and one the writer no longer holds (KEEP_LAST depth 1) is
  lost. Small samples arriving with them (tracker poses) are caught too. With a 16 MB
  segment the same streams arrive whole (BENCHMARKS.md, node section).

  Use it for the camera driver and the calibration node (every process on the image path):
      export FASTDDS_DEFAULT_PROFILES_FILE=/path/to/fastdds_large_data.xml
  It keeps UDPv4 for other hosts. Memory: 16 MB of /dev/shm per process.
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>shm_large_segment</transport_id>
        <type>SHM</type>
        <segment_size>16777216</segment_size>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>udpv4</transport_id>
        <type>UDPv4</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="camcal_large_data" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>shm_large_segment</transport_id>
          <transport_id>udpv4</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
