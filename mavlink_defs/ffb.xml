<?xml version="1.0"?>
<!--
  The ffb project's MAVLink dialect: pymavlink's common.xml plus the messages
  the bundled SITL plant and the companion exchange beyond it.

  Message ids 47000-47009 are reserved by this project; no dialect shipped with
  pymavlink uses them (tests/unit/test_dialect.py checks that).

  Frames on the wire follow MAVLink: earth NED, body FRD. Actuator quantities
  have no frame. Every time stamp is the plant's simulated time in
  microseconds since the start of the simulation (real hardware: time since
  boot).
-->
<mavlink>
  <include>common.xml</include>
  <version>3</version>
  <dialect>0</dialect>
  <enums>
    <enum name="FFB_VEHICLE">
      <description>Which vehicle model a plant simulates.</description>
      <entry value="1" name="FFB_VEHICLE_TRIROTOR">
        <description>Tri-rotor: 3 motors on 3 tilt servos. values[0..2] motor speeds (rad/s), values[3..5] servo angles (rad).</description>
      </entry>
      <entry value="2" name="FFB_VEHICLE_QUADROTOR_TRAINER">
        <description>Hinged quadrotor trainer (Quanser 3 DOF Hover). values[0..3] rotor voltages actually applied (V).</description>
      </entry>
    </enum>
    <enum name="FFB_PLANT_FLAGS" bitmask="true">
      <description>Plant condition flags.</description>
      <entry value="1" name="FFB_PLANT_FLAGS_LOCKSTEP"><description>The plant runs in lockstep: it waits for the answer to each state.</description></entry>
      <entry value="2" name="FFB_PLANT_FLAGS_ACTUATOR_FAILSAFE"><description>No valid command within the timeout: actuators are in the plant's failsafe.</description></entry>
      <entry value="4" name="FFB_PLANT_FLAGS_CRASHED"><description>The vehicle hit the ground plane; the state is frozen.</description></entry>
      <entry value="8" name="FFB_PLANT_FLAGS_SATURATED"><description>At least one actuator command was clamped to its limit.</description></entry>
    </enum>
  </enums>
  <messages>
    <message id="47000" name="FFB_ACTUATOR_STATE">
      <description>Actuator state of the simulated (or instrumented) vehicle. Sent as the last message of each state frame (after ATTITUDE and LOCAL_POSITION_NED): its time_usec stamps the whole frame, and in lockstep the answer must echo it.</description>
      <field type="uint64_t" name="time_usec" units="us">Plant time of this state frame.</field>
      <field type="float[8]" name="values">Actuator states, meaning by vehicle (see FFB_VEHICLE); unused entries are 0.</field>
      <field type="uint8_t" name="vehicle" enum="FFB_VEHICLE">Vehicle model.</field>
      <field type="uint8_t" name="count">Number of used entries in values.</field>
      <field type="uint8_t" name="flags" enum="FFB_PLANT_FLAGS" display="bitmask">Plant condition.</field>
    </message>
    <message id="47001" name="FFB_PLANT_STATUS">
      <description>Plant health counters, sent at 1 Hz and whenever a counter changes in lockstep.</description>
      <field type="uint64_t" name="time_usec" units="us">Plant time.</field>
      <field type="uint32_t" name="commands_accepted">Actuator commands applied.</field>
      <field type="uint32_t" name="commands_rejected">Actuator commands rejected (non-finite, wrong time stamp, wrong sender, wrong length), and any packet rejected by MAVLink 2 signing.</field>
      <field type="uint32_t" name="commands_clamped">Actuator commands with at least one entry clamped to its limit.</field>
      <field type="uint32_t" name="packets_malformed">Received bytes that did not parse as MAVLink (bad CRC, truncated, unknown id).</field>
      <field type="uint32_t" name="failsafe_entries">Times the plant's actuator failsafe engaged.</field>
      <field type="uint8_t" name="flags" enum="FFB_PLANT_FLAGS" display="bitmask">Plant condition.</field>
    </message>
  </messages>
</mavlink>
