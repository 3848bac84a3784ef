<?xml version="1.0" encoding="UTF-8"?>
<!-- Fast DDS profile of the launcher's own participants only (the graph monitor and the domain
     probe of knee_bringup/isolation.py), never of the run's nodes.  The monitor announces itself
     every 200 ms instead of every 3 s: a participant that missed its peers' first announcements
     (on localhost discovery a new participant only guesses a few peer ports) answers the next
     one, so a stranger on the run's domain is discovered within a few hundred ms instead of
     2-3 s (measured: 0.0-0.06 s against 0.0 or 2.3 s). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="knee_launch_monitor" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseAnnouncement><sec>0</sec><nanosec>200000000</nanosec></leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
