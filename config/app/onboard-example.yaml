# The app on the aircraft: Pixhawk over mavlink-router, servos and force sensor on can0.
# `companion install-service` copies it to /etc/companion/profile.yaml: adjust the CAN ids
# and servo directions there. `shipped:NAME` is a file of the installed package's config/.
include: [shipped:vehicle.yaml, shipped:gains.yaml, shipped:plant.yaml, shipped:realistic.yaml]
app:
  mission: paper      # a shipped mission by name, or the path of your own, e.g. /etc/companion/mission.yaml
  controller: rbfnn
  log_dir: /var/log/companion
  on_stop: land
devices:
  autopilot: {backend: mavlink, url: "udpin:127.0.0.1:14540", flavour: px4, system_id: 1}
  joints:
    backend: can
    interface: socketcan
    channel: can0
    # can_id 1..127; model sets the MIT ranges and the temperature byte's offset (40 for the
    # shipped models: check a cold servo reads the room temperature, else set
    # temperature_offset_c, e.g. 0 for firmware that sends plain degC); max_speed_rad_s: the
    # fastest a joint really turns (replies implying more are not believed; default the
    # model's 50 rad/s range)
    servos:
      - {can_id: 11, model: AK80-9, direction: 1}
      - {can_id: 12, model: AK80-9, direction: 1}
      - {can_id: 13, model: AK80-9, direction: 1}
  # rate_hz: the RFT's configured output rate (default 200 Hz); readings arriving faster are not believed
  force_sensor: {backend: can, interface: socketcan, channel: can0, rate_hz: 200}  # the shipped DBC
platform:
  output_mode: attitude       # PX4 >= 1.14 and ArduPilot take attitude + thrust, not torques
  rate_hz: 250.0
# Latency compensation and the gentler translation gains of realistic.yaml (validated in
# simulation in this mode: tests/test_app_attitude_mode.py). Set the autopilot's attitude
# loop to your PX4 tuning (estimation.autopilot_attitude_wn_rad_s) and keep the servos'
# one-period command delay of the MIT protocol at 1 kHz.
estimation:
  joint_command_delay_ticks: 1
