# A microcontroller I/O board on a serial port (docs/hardware/serial.md), set up for the serial
# twin:   pneumatic twin serial --device config/devices/serial_twin.yaml --pty /tmp/pneumatic_serial
# For a real board change `port` and the scaling to the bench's sensors; keys not given take the
# defaults named in the comments.
driver: serial
serial:
  port: /tmp/pneumatic_serial  # the twin's --pty link; a real board: /dev/ttyACM0 or /dev/serial/by-id/...
  baud: 921600  # bit/s (default 921600); a 19-byte sample at 200 Hz needs >= 38400
  rate_hz: 200.0  # Hz, the board's sample timer (default 200)
  timeout_periods: 3.0  # no sample for this many periods -> timeout (> 1; default 3)
  crc_burst: 5  # this many bad frames in a row -> crc (default 5)
  frozen_encoder:
    samples: 50  # count unchanged this many samples (0.25 s) ...
    min_voltage: 5.0  # ... while the valve holds at least this, V -> frozen_encoder
  adc:
    bits: 16  # codes 0 .. 2^bits - 1 (a 12-bit ADC's firmware sends its code << 4 with bits 16, or bits 12)
    reference_v: 3.3  # V at the top code
  encoder:
    metres_per_count: 1.27e-4  # m per count: 200 lines per inch, x1 decoding (x4: 3.175e-5)
    direction: 1  # +1: the count rises as the rod extends; -1: it falls
    zero_count: 0  # count at mid-stroke (the firmware zeroes the counter at its index or on start)
  pressure_1:  # cap side, absolute
    signal: current  # 4-20 mA across shunt_ohm; below 3.6 mA = wire break
    shunt_ohm: 150.0  # 20 mA -> 3.0 V at the ADC
    low_pa: 0.0  # Pa at 4 mA
    high_pa: 6.0e+6  # Pa at 20 mA
    offset_pa: 0.0  # added after scaling (zero calibration), Pa
  pressure_2:  # rod side, absolute
    signal: current
    shunt_ohm: 150.0
    low_pa: 0.0
    high_pa: 6.0e+6
  supply:  # optional: leave the section out for a bench without a supply sensor (NaN)
    signal: voltage  # a 0.5-4.5 V sensor through a divider to the ADC's 3.3 V
    low_v: 0.3  # V at the ADC at low_pa
    high_v: 3.0  # V at the ADC at high_pa
    margin_v: 0.2  # outside [low_v - margin, high_v + margin] -> out_of_range
    low_pa: 0.0
    high_pa: 1.0e+7
  valve:
    full_scale_v: 10.0  # V at code +-32767
    null_offset_v: 0.0  # added to every command: the voltage that centres the spool, V
  limits:
    voltage_v: 10.0  # commands clipped to +- this, V
    position_m: 0.26  # |position| beyond this -> out_of_range (half stroke 0.25 m + margin)
