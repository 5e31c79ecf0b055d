<?xml version="1.0"?>
<!--
  nutsedge MAVLink dialect: the standard common set plus one spray-target message.

  Generated at first use by edge/mavlink/dialect.py with pymavlink's mavgen into a cache folder
  (never committed). common.xml, standard.xml and minimal.xml are copied from the installed
  pymavlink next to this file in that folder, because mavgen resolves <include> relative to the
  including XML's folder.
-->
<mavlink>
  <include>common.xml</include>
  <version>3</version>
  <dialect>0</dialect>
  <enums>
    <enum name="NUTSEDGE_TARGET_FLAGS" bitmask="true">
      <description>What a NUTSEDGE_SPRAY_TARGET message means for the target it names.</description>
      <entry value="1" name="NUTSEDGE_TARGET_FLAGS_NEW">
        <description>First report of this target id.</description>
      </entry>
      <entry value="2" name="NUTSEDGE_TARGET_FLAGS_UPDATE">
        <description>A later, refined report of a target id already sent; replaces the earlier one.</description>
      </entry>
      <entry value="4" name="NUTSEDGE_TARGET_FLAGS_CANCEL">
        <description>Do not spray this target id (sent earlier by mistake or no longer confirmed).</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="52100" name="NUTSEDGE_SPRAY_TARGET">
      <description>One nutsedge plant to spot-spray, in the cart frame (x forward, y right, z down; origin at the nozzle bar centre) at the moment its image was captured. The sprayer moves the target by the distance travelled since time_capture_usec.</description>
      <field type="uint64_t" name="time_capture_usec" units="us">Capture time of the image the target was found in, in the autopilot's time base (time since its boot, from TIMESYNC).</field>
      <field type="uint32_t" name="target_id">Target id, unique per run; one plant keeps one id across sightings.</field>
      <field type="float" name="x_m" units="m">Plant centre, forward of the nozzle bar (cart frame x) at capture time.</field>
      <field type="float" name="y_m" units="m">Plant centre, right of the cart centre line (cart frame y).</field>
      <field type="float" name="radius_m" units="m">Radius of the disc to spray around the centre.</field>
      <field type="float" name="confidence">Detector confidence, 0..1.</field>
      <field type="uint8_t" name="target_system">System ID of the sprayer (0 for broadcast).</field>
      <field type="uint8_t" name="target_component">Component ID of the sprayer (0 for broadcast).</field>
      <field type="uint8_t" name="flags" enum="NUTSEDGE_TARGET_FLAGS" display="bitmask">NEW, UPDATE or CANCEL.</field>
    </message>
  </messages>
</mavlink>
