<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS participant profile used by the tests, closed_loop and the launch file: more and
     faster initial discovery announcements, so a late-joining subscriber matches in ~0.2-0.4 s
     instead of 3-4 s (platform-notes.md). Selected with FASTRTPS_DEFAULT_PROFILES_FILE. -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="scene_decider_fast_discovery" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <initialAnnouncements>
              <count>20</count>
              <period>
                <sec>0</sec>
                <nanosec>50000000</nanosec>
              </period>
            </initialAnnouncements>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
