// pneumatic_io: reference firmware of the serial I/O board (docs/hardware/serial.md).
//
// A microcontroller with a quadrature encoder input, three ADC channels (pressure 1, pressure 2,
// supply), a DAC (or filtered PWM) driving the valve amplifier, and a timer interrupt at 200 Hz.
// Written for a Teensy 4.x (IntervalTimer, 12-bit ADC and DAC-style analogWrite); other boards
// need their own timer and encoder peripheral. It is the device side of
// pneumatic_control/plant/serial_frame.py: the constants below must equal that module's
// (test/firmware/test_firmware_frame.py parses this file and compares them). Not built here.
//
// Every period the timer interrupt latches the encoder count and the three ADC codes, applies the
// newest valid command to the valve and queues one sample frame; loop() sends it and parses the
// host's command frames. No valid command for WATCHDOG_PERIODS periods, a CMD_SAFE command, or
// no CMD_ENABLE yet: the valve output goes to its safe value (0 V, spool centred).

#include <Arduino.h>
#include <IntervalTimer.h>

// --- frame protocol (same values as serial_frame.py) ------------------------------------------
#define SAMPLE_SYNC_0 0xA5
#define SAMPLE_SYNC_1 0x5A
#define COMMAND_SYNC_0 0xA5
#define COMMAND_SYNC_1 0xC3
constexpr uint8_t SAMPLE_LEN = 19;   // bytes, CRC included
constexpr uint8_t COMMAND_LEN = 9;   // bytes, CRC included
// byte offsets of the sample frame's fields (little-endian)
constexpr uint8_t SAMPLE_OFF_SEQ = 2;         // uint16
constexpr uint8_t SAMPLE_OFF_ENCODER = 4;     // int32
constexpr uint8_t SAMPLE_OFF_ADC_P1 = 8;      // uint16
constexpr uint8_t SAMPLE_OFF_ADC_P2 = 10;     // uint16
constexpr uint8_t SAMPLE_OFF_ADC_SUPPLY = 12; // uint16
constexpr uint8_t SAMPLE_OFF_VALVE = 14;      // int16
constexpr uint8_t SAMPLE_OFF_STATUS = 16;     // uint8
constexpr uint8_t SAMPLE_OFF_CRC = 17;        // uint16
// byte offsets of the command frame's fields
constexpr uint8_t COMMAND_OFF_SEQ = 2;    // uint16
constexpr uint8_t COMMAND_OFF_VALVE = 4;  // int16
constexpr uint8_t COMMAND_OFF_FLAGS = 6;  // uint8
constexpr uint8_t COMMAND_OFF_CRC = 7;    // uint16
// CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, MSB first, no final XOR
constexpr uint16_t CRC_POLY = 0x1021;
constexpr uint16_t CRC_INIT = 0xFFFF;
constexpr uint16_t CRC_CHECK = 0x29B1;  // CRC of "123456789"
// status bits of a sample frame
constexpr uint8_t STATUS_ENABLED = 0x01;
constexpr uint8_t STATUS_SAFE = 0x02;
constexpr uint8_t STATUS_CMD_TIMEOUT = 0x04;
constexpr uint8_t STATUS_ADC_FAULT = 0x08;
constexpr uint8_t STATUS_OVERRUN = 0x10;
// flag bits of a command frame
constexpr uint8_t CMD_ENABLE = 0x01;
constexpr uint8_t CMD_SAFE = 0x02;
constexpr int16_t VALVE_CODE_MAX = 32767;  // +- valve full scale
constexpr uint8_t WATCHDOG_PERIODS = 4;    // periods without a valid command -> safe
constexpr uint32_t RATE_HZ = 200;          // sample timer, Hz

// --- board wiring --------------------------------------------------------------------------
constexpr uint32_t BAUD = 921600;  // USB CDC ignores it; a UART needs >= 38400 at 200 Hz
constexpr uint8_t PIN_ENC_A = 2;
constexpr uint8_t PIN_ENC_B = 3;
constexpr uint8_t PIN_P1 = A0;
constexpr uint8_t PIN_P2 = A1;
constexpr uint8_t PIN_SUPPLY = A2;
constexpr uint8_t PIN_VALVE = A21;  // DAC0 of a Teensy 3.6; a PWM pin through an RC filter elsewhere
constexpr uint8_t ADC_BITS = 12;    // the ADC's resolution; codes are sent left-justified to 16 bits
constexpr uint8_t DAC_BITS = 12;    // 0 = -full scale, mid-code = 0 V, top = +full scale

// --- state shared with the timer interrupt --------------------------------------------------
volatile int32_t encoder_count = 0;
volatile int16_t command_valve = 0;
volatile uint8_t command_flags = 0;
volatile uint8_t command_age = 255;
volatile uint16_t last_command_seq = 0;
volatile bool sample_ready = false;
uint8_t sample_frame[SAMPLE_LEN];
uint16_t sample_seq = 0;
bool enabled = false;
IntervalTimer sample_timer;

uint16_t crc16_ccitt_false(const uint8_t *data, size_t len) {
  uint16_t crc = CRC_INIT;
  for (size_t i = 0; i < len; ++i) {
    crc ^= (uint16_t)data[i] << 8;
    for (uint8_t b = 0; b < 8; ++b) {
      crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ CRC_POLY) : (uint16_t)(crc << 1);
    }
  }
  return crc;
}

static void put_u16(uint8_t *p, uint16_t v) { p[0] = v & 0xFF; p[1] = v >> 8; }
static void put_u32(uint8_t *p, uint32_t v) { for (uint8_t i = 0; i < 4; ++i) p[i] = (v >> (8 * i)) & 0xFF; }
static uint16_t get_u16(const uint8_t *p) { return (uint16_t)p[0] | ((uint16_t)p[1] << 8); }

// quadrature decoding, x1 on A's rising edge (x4: also A falling and both B edges)
void on_encoder_a() {
  if (digitalReadFast(PIN_ENC_B)) --encoder_count; else ++encoder_count;
}

static uint16_t adc_code(uint8_t pin) { return (uint16_t)(analogRead(pin) << (16 - ADC_BITS)); }

static void write_valve(int16_t code) {
  // -VALVE_CODE_MAX .. VALVE_CODE_MAX -> 0 .. 2^DAC_BITS - 1, mid-code = 0 V
  const int32_t top = (1 << DAC_BITS) - 1;
  analogWrite(PIN_VALVE, (int)(((int32_t)code + VALVE_CODE_MAX) * top / (2 * (int32_t)VALVE_CODE_MAX)));
}

// the 200 Hz timer: latch, apply the command, queue the sample
void on_sample_timer() {
  uint8_t status = 0;
  if (sample_ready) status |= STATUS_OVERRUN;  // loop() had not sent the previous frame yet
  if (command_age < 255) ++command_age;
  if (command_flags & CMD_SAFE) enabled = false;
  else if (command_flags & CMD_ENABLE) enabled = true;
  int16_t valve = 0;
  if (command_age > WATCHDOG_PERIODS) {
    status |= STATUS_SAFE | (enabled ? STATUS_CMD_TIMEOUT : 0);
  } else if (!enabled) {
    status |= STATUS_SAFE;
  } else {
    valve = command_valve;
    status |= STATUS_ENABLED;
  }
  write_valve(valve);
  uint8_t *f = sample_frame;
  f[0] = SAMPLE_SYNC_0;
  f[1] = SAMPLE_SYNC_1;
  put_u16(f + SAMPLE_OFF_SEQ, sample_seq++);
  put_u32(f + SAMPLE_OFF_ENCODER, (uint32_t)encoder_count);
  put_u16(f + SAMPLE_OFF_ADC_P1, adc_code(PIN_P1));
  put_u16(f + SAMPLE_OFF_ADC_P2, adc_code(PIN_P2));
  put_u16(f + SAMPLE_OFF_ADC_SUPPLY, adc_code(PIN_SUPPLY));
  put_u16(f + SAMPLE_OFF_VALVE, (uint16_t)valve);
  f[SAMPLE_OFF_STATUS] = status;
  put_u16(f + SAMPLE_OFF_CRC, crc16_ccitt_false(f, SAMPLE_OFF_CRC));
  sample_ready = true;
}

// command parser: sync search, fixed length, CRC; a bad frame resynchronises one byte later
uint8_t rx[COMMAND_LEN];
uint8_t rx_len = 0;

static void drop_first() { memmove(rx, rx + 1, --rx_len); }

// drop bytes until the buffer starts with (a prefix of) the command sync
static void resync() {
  for (;;) {
    while (rx_len > 0 && rx[0] != COMMAND_SYNC_0) drop_first();
    if (rx_len > 1 && rx[1] != COMMAND_SYNC_1) { drop_first(); continue; }
    return;
  }
}

static void take_command() {
  int16_t valve = (int16_t)get_u16(rx + COMMAND_OFF_VALVE);
  if (valve > VALVE_CODE_MAX) valve = VALVE_CODE_MAX;
  if (valve < -VALVE_CODE_MAX) valve = -VALVE_CODE_MAX;
  noInterrupts();
  command_valve = valve;
  command_flags = rx[COMMAND_OFF_FLAGS];
  last_command_seq = get_u16(rx + COMMAND_OFF_SEQ);
  command_age = 0;
  interrupts();
}

static void read_commands() {
  while (Serial.available() > 0) {
    rx[rx_len++] = (uint8_t)Serial.read();
    resync();
    if (rx_len < COMMAND_LEN) continue;
    if (get_u16(rx + COMMAND_OFF_CRC) == crc16_ccitt_false(rx, COMMAND_OFF_CRC)) {
      take_command();
      rx_len = 0;
    } else {
      drop_first();  // a corrupt frame: search again from its second byte
      resync();
    }
  }
}

void setup() {
  Serial.begin(BAUD);
  analogReadResolution(ADC_BITS);
  analogWriteResolution(DAC_BITS);
  write_valve(0);
  pinMode(PIN_ENC_A, INPUT_PULLUP);
  pinMode(PIN_ENC_B, INPUT_PULLUP);
  attachInterrupt(digitalPinToInterrupt(PIN_ENC_A), on_encoder_a, RISING);
  sample_timer.begin(on_sample_timer, 1000000UL / RATE_HZ);  // period in microseconds
}

void loop() {
  read_commands();
  if (sample_ready) {
    uint8_t out[SAMPLE_LEN];
    noInterrupts();
    memcpy(out, sample_frame, SAMPLE_LEN);
    sample_ready = false;
    interrupts();
    Serial.write(out, SAMPLE_LEN);
  }
}
