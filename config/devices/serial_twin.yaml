# A microcontroller I/O board on a serial port (docs/hardware/serial.md), set up for the serial
# twin:   pneumatic twin serial --device config/devices/serial_twin.yaml --pty /tmp/pneumatic_serial
# The codes are those of the reference firmware (firmware/pneumatic_io): 12-bit ADC codes sent
# left-justified to 16 bits against a 3.3 V reference, and a +-32767 valve code for +-10 V. For a
# real board change `serial.port` and the channels' calibration; keys not given take the defaults
# named in the comments. The channel keys are the same for every driver (pneumatic_control/plant/devices.py).
name: serial twin (pty)
driver: serial
serial:
  port: /tmp/pneumatic_serial  # the twin's --pty link; a real board: /dev/ttyACM0 or /dev/serial/by-id/...
  baud: 921600           # bit/s (default 921600); a 19-byte sample at 200 Hz needs >= 38400
  rate_hz: 200.0         # Hz, the board's sample timer (default 200)
  timeout_periods: 3.0   # no sample for this many periods -> timeout (> 1; default 3)
  crc_burst: 5           # this many bad frames in a row -> crc (default 5)
valve:
  counts_per_volt: 3276.7  # valve code per V: +-32767 = +-10 V
  null_offset_v: 0.0       # V added to every command (the valve's centre)
  u_max_v: 10.0            # command range +-u_max, V
pressure_1:                # cap side, absolute
  signal: current          # 4-20 mA transmitter across a 150 ohm shunt
  counts_per_unit: 2978.86 # codes per mA: 65535 / 3.3 V * 0.150 V/mA
  span_pa: [0.0, 6.0e+6]   # absolute pressure at 4 mA and 20 mA, Pa
  offset_pa: 0.0           # added after scaling (zero calibration), Pa
  range_pa: [5.0e+4, 5.0e+6]  # plausible, Pa (outside: out_of_range)
  wire_break_ma: 3.6       # below: wire break, mA (NAMUR NE 43)
pressure_2:                # rod side, absolute
  signal: current
  counts_per_unit: 2978.86
  span_pa: [0.0, 6.0e+6]
  offset_pa: 0.0
  range_pa: [5.0e+4, 5.0e+6]
  wire_break_ma: 3.6
supply_pressure:           # optional: leave it out for a bench without a supply sensor (NaN)
  signal: voltage          # a 0-10 V transmitter through a 10:3 divider
  counts_per_unit: 5957.7  # codes per V of the transmitter: 65535 / 3.3 V * 0.3
  span_pa: [0.0, 1.0e+7]   # absolute pressure at 0 V and 10 V, Pa
  range_pa: [5.0e+4, 6.0e+6]
encoder:
  metres_per_count: 1.27e-4  # m per count: 200 lines per inch, x1 decoding (x4: 3.175e-5)
  direction: 1             # +1: the count rises as the rod extends; -1: it falls
  zero_count: 0            # count at mid-stroke (the firmware zeroes its counter at start)
  range_m: [-0.26, 0.26]   # plausible positions, m
  frozen_samples: 50       # unchanged count for this many samples (0.25 s) ...
  frozen_voltage_v: 5.0    # ... with |u| above this, V: frozen_encoder
  stroke_m: [-0.25, 0.25]  # end stops, m: a still counter there is the piston at its stop
  end_margin_m: 0.005      # m
