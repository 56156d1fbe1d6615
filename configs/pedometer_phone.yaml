# Steps of a phone walk from its accelerometer (e.g. the Oxford step-counter CSVs), to DIR/steps.csv.
# Run:  fusionkit run configs/pedometer_phone.yaml \
#         --input ../shared/data/oxford_step_counter/validation/user1_hand_1506421989895.csv --output runs/steps
# steps.csv has one row per detected step: t_ns (the recording's clock), the cumulative count, the stride.
name: pedometer_phone                  # a name for reports and run.json
description: accelerometer-magnitude step detection with Weinberg strides
input:
  reader: csv_imu                      # accelerometer CSV reader
  params:
    columns: {t: 0, accel_x: 1, accel_y: 2, accel_z: 3}  # Oxford layout: t ns, accel x y z m/s^2, no gyro
    time_unit: ns                      # unit of the time column
    accel_unit: m/s^2                  # unit of the accelerometer columns
    header: "no"                       # the Oxford files have no header row
  streams:
    imu: {type: imu, source: imu}      # ~100 Hz accelerometer samples (gyro NaN: not used)
frames: []                             # no extrinsics needed
nodes:
  steps:
    plugin: pedometer                  # `fusionkit schema pedometer` lists every parameter
    inputs: {imu: imu}                 # an optional 'pose' input gives the heading of each step
    outputs: {steps: steps}            # StepEvent records: stride, heading, 2D displacement + covariance
    params:
      rate_hz: 100.0                   # |a| is resampled to this uniform rate, Hz
      band_low_hz: 0.5                 # band-pass lower edge (removes gravity), Hz
      band_high_hz: 3.0                # band-pass upper edge (keeps the walking rhythm), Hz
      threshold_factor: 0.6            # a peak must exceed this times the running RMS
      min_peak_m_s2: 0.3               # ...and this absolute level, m/s^2
      min_step_interval_s: 0.3         # peaks closer than this are one step, s
      weinberg_k: 0.42                 # stride = K (a_max - a_min)^(1/4), m/(m/s^2)^(1/4); calibrate it
      heading_offset_rad: 0.0          # walking direction relative to the device yaw, rad
  steps_out:
    plugin: steps_csv                  # writes each step as it arrives
    inputs: {steps: steps}             # the step stream
    params:
      path: steps.csv                  # relative paths are inside the run's --output directory
scheduler:
  mode: offline                        # as fast as possible
