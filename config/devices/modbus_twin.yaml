# The Modbus TCP hardware twin (pneumatic twin modbus --port 5020 --device config/devices/modbus_twin.yaml):
# the simulated cylinder behind a Modbus server on loopback, raw values encoded as a real I/O module's.
# A bench's file has the same keys with its own addresses and calibration (docs/HARDWARE.md).
name: modbus twin (loopback)
driver: modbus
modbus:
  host: 127.0.0.1
  port: 5020
  device_id: 1
  timeout_s: 0.004          # longest wait for one reply, s (below the 5 ms period)
  connect_timeout_s: 1.0    # longest wait to connect, s
  input_registers:          # function code 4, 0-based addresses
    pressure_1: 0           # analog input, raw counts
    pressure_2: 1
    supply_pressure: 2
    encoder: 3              # 32-bit counter: low word here, high word at encoder + 1
  holding_registers:        # function code 3 / 6
    valve: 0                # analog output, signed 16-bit counts
valve:
  counts_per_volt: 3200.0   # raw counts per V: +-10 V = +-32000
  null_offset_v: 0.0        # V added to every command (the valve's centre)
  u_max_v: 10.0             # command range +-u_max, V
pressure_1:
  signal: current           # 4-20 mA transmitter
  counts_per_unit: 2000.0   # raw counts per mA
  span_pa: [0.0, 6.0e6]     # absolute pressure at 4 mA and 20 mA, Pa
  offset_pa: 0.0            # added after scaling, Pa
  range_pa: [5.0e4, 5.0e6]  # plausible, Pa (outside: out_of_range)
  wire_break_ma: 3.6        # below: wire break, mA
pressure_2:
  signal: current
  counts_per_unit: 2000.0
  span_pa: [0.0, 6.0e6]
  offset_pa: 0.0
  range_pa: [5.0e4, 5.0e6]
  wire_break_ma: 3.6
supply_pressure:
  signal: current
  counts_per_unit: 2000.0
  span_pa: [0.0, 6.0e6]
  offset_pa: 0.0
  range_pa: [5.0e4, 5.0e6]
  wire_break_ma: 3.6
encoder:
  metres_per_count: 1.0e-6  # m per count
  direction: 1              # +1: the count rises on extension
  zero_count: -2147383648   # count at mid-stroke (pneumatic io home); the twin's counter wraps near here
  range_m: [-0.26, 0.26]    # plausible positions, m
  frozen_samples: 20        # unchanged count for this many samples with |u| > frozen_voltage_v: frozen
  frozen_voltage_v: 2.0     # V
  stroke_m: [-0.25, 0.25]   # end stops, m: a still counter there is the piston at its stop
  end_margin_m: 0.005       # m
