#!/usr/bin/env bash
# Regenerates docs/ROBUSTNESS.md (and its figures) from the commands it quotes (run from the
# repository root after `make install`; the live ROS runs go through scripts/isolated, as root).
# Usage: scripts/make_robustness.sh [--quick] [--out FILE] [--cluster ADDRESS|local:N] [--estimate]
#   --quick: every block with a much smaller workload (Monte Carlo 20 plants, 5 s runs, one case
#     for the identification acceptance, 8 s fault runs) to check the script end to end in a few
#     minutes; it writes to a temporary file (printed) unless --out is given, and its figures
#     next to it, never over docs/.
#   --out FILE: where the page goes (default docs/ROBUSTNESS.md; --quick: a temporary file).
#   --cluster: run every `pneumatic robustness` block on that engine (same result to the bit,
#     docs/RESULTS.md "Sweeps on a cluster"; the block quotes the command without it).
#   --estimate: run nothing; measure the engine's throughput and print how long each
#     `pneumatic robustness` block would take at it (bench/bench_cluster.py --estimate).
# PNEUMATIC / PYTHON: override the commands (default .venv/bin/pneumatic, .venv/bin/python), e.g.
#   PYTHON=/path/venv/bin/python PNEUMATIC="/path/venv/bin/python -m pneumatic_control.cli".
set -euo pipefail
cd "$(dirname "$0")/.."
read -r -a PN <<< "${PNEUMATIC:-.venv/bin/pneumatic}"
read -r -a PY <<< "${PYTHON:-.venv/bin/python}"
out=""; quick=0; estimate=0; cluster=()
while [ $# -gt 0 ]; do
  case "$1" in
    --quick) quick=1 ;;
    --estimate) estimate=1 ;;
    --out) [ $# -ge 2 ] || { echo "make_robustness.sh: --out needs FILE" >&2; exit 2; }
           out=$2; shift ;;
    --out=*) out=${1#--out=} ;;
    --cluster) [ $# -ge 2 ] || { echo "make_robustness.sh: --cluster needs ADDRESS or local:N" >&2; exit 2; }
               cluster=(--cluster "$2"); shift ;;
    --cluster=*) cluster=(--cluster "${1#--cluster=}") ;;
    *) echo "make_robustness.sh: unknown option $1 (see the header of the script)" >&2; exit 2 ;;
  esac
  shift
done
# Workloads: full, or --quick.
if [ "$quick" = 1 ]; then
  MC=20; MEANS_MC=10; SHORT=(--duration 5); IDENT_CASES=1; FAULT_S=8; REPEAT=2
else
  MC=1000; MEANS_MC=100; SHORT=(); IDENT_CASES=1,2,3,4; FAULT_S=20; REPEAT=15
fi
# The `pneumatic robustness` blocks, in the order quoted below (--estimate times them).
STUDIES=("robustness --monte-carlo $MC${SHORT[*]:+ ${SHORT[*]}}"
         "robustness --monte-carlo $MC --no-measured-supply --quiet${SHORT[*]:+ ${SHORT[*]}}"
         "robustness --bsmc-preset 200hz-nominal --pid-preset 200hz-nominal --monte-carlo $MC${SHORT[*]:+ ${SHORT[*]}}"
         "robustness --monte-carlo $MC --no-adaptation --quiet${SHORT[*]:+ ${SHORT[*]}}"
         "robustness --monte-carlo $MC --no-friction-adaptation --quiet${SHORT[*]:+ ${SHORT[*]}}")
if [ "$estimate" = 1 ]; then
  exec "${PY[@]}" bench/bench_cluster.py --estimate ${cluster[@]+"${cluster[@]}"} "${STUDIES[@]}"
fi
if [ -z "$out" ]; then
  if [ "$quick" = 1 ]; then out=$(mktemp -d)/ROBUSTNESS.md; else out=docs/ROBUSTNESS.md; fi
fi
mkdir -p "$(dirname "$out")"
# Figures: docs/figures for the real page; next to the page for any other --out.
if [ "$out" = docs/ROBUSTNESS.md ]; then figdir=docs/figures; fig=figures; else figdir=$(dirname "$out")/figures; fig=figures; fi
mkdir -p "$figdir"
work=out/robustness   # bags and model files of the identification blocks (git-ignored)
rm -rf "$work"; mkdir -p "$work"
tmp=$(mktemp)
# A block: the command, its output (stdout and stderr), and its wall time below the block.
# run_rc also accepts a nonzero exit status (printed last in the block).
block() {
  local ok=$1; shift
  local t0=$SECONDS rc=0
  echo '```'; echo "\$ $*"
  "$@" 2>&1 || rc=$?
  [ "$rc" = 0 ] || echo "(exit status $rc)"
  echo '```'
  echo "($((SECONDS - t0)) s wall)"
  if [ "$rc" != 0 ] && [ "$ok" = 0 ]; then echo "make_robustness.sh: '$*' failed (exit status $rc)" >&2; exit 1; fi
}
run() { block 0 "$@"; }
run_rc() { block 1 "$@"; }
# A block of stdout only (the command's progress lines on stderr are dropped).
run_stdout() {
  local t0=$SECONDS
  echo '```'; echo "\$ $* 2>/dev/null"
  "$@" 2>/dev/null
  echo '```'
  echo "($((SECONDS - t0)) s wall)"
}
# A `pneumatic robustness` block: quoted without --cluster, run with it.
study() {
  local t0=$SECONDS
  echo '```'; echo "\$ ${PN[*]} robustness $*"
  "${PN[@]}" robustness "$@" ${cluster[@]+"${cluster[@]}"} 2>&1
  echo '```'
  echo "($((SECONDS - t0)) s wall)"
}
cbase=$("${PY[@]}" -c "from pneumatic_control.core.scenarios import get_scenario; print(get_scenario('ident').plant.sonic_conductance)")
cond_x() { "${PY[@]}" -c "import sys; print(repr(float(sys.argv[1]) * float(sys.argv[2])))" "$cbase" "$1"; }
{
cat <<'HEAD'
# Robustness: the cylinder the controller is really on

A real cylinder never matches its design model: the payload, the supply regulator, the valve and
the seals all differ from the datasheet. This page measures what that does to BSMC+ESO and to the
PID baseline, why, what the presets and the design model do about it, and how a drive is
commissioned on its own cylinder (identification, online flow-gain and friction estimation, the
valve law chosen online). It is generated
by `scripts/make_robustness.sh`: every block is the output of the command printed in it, at the
commit below, with its wall time under the block (timings vary with the machine's load; the
tables are deterministic for a seed). Run the commands from the repository root after `make
install` (`pneumatic` is `.venv/bin/pneumatic`).

HEAD
echo "This file was generated on $(date +%F) at commit $(git describe --always --dirty) on $(uname -m),"
echo "$(nproc) cores, $(uname -sr)$([ "$quick" = 1 ] && echo ' (--quick: reduced workloads, not the page of record)')."
[ ${#cluster[@]} -eq 0 ] || echo "The \`pneumatic robustness\` blocks ran with \`${cluster[*]}\` (the same result to the bit)."
cat <<'STUDY'

## The study: `pneumatic robustness`

The true plant changes; the design model of the ESO and the BSMC (Eq. 10) and the gains of both
controllers stay as designed, for the case's nominal plant (`simulate(..., plant=changed)` keeps the
design model nominal; `--model matched` gives each run a model of its own plant, for contrast).
One value of the design model follows the true plant by default: its supply pressure, which the
`measurement` topic carries (`supply_pressure`, a supply sensor) and `eso_node` and
`controller_node` take into their design model (parameter `measured_supply`, default true;
`pneumatic_control/core/supply.py`). The study models the same (`simulate(...,
measured_supply=True)`, the default); `--no-measured-supply` keeps the model's own supply (a bench
without a supply sensor).

* **One at a time**: each value of each factor alone, every other parameter nominal.
* **Monte Carlo**: `N` plants, each with every factor drawn at once, independently, seeded
  (`--seed` also seeds the pressure noise): log-uniform for factors on the case's value, uniform
  for absolute values. The same draws go to every case.
* Per run: RMSE, max |error|, share of saturated samples, the ratio to the same controller's
  nominal RMSE on the case ("x nominal"), BSMC RMSE / PID RMSE, and the flags below. The Monte
  Carlo table gives median, 95th percentile (p95), max, p95 over nominal, the share of unstable
  runs and the share of plants on which the BSMC beats the PID.
  The last line counts the robustness targets for the BSMC that the study covers
  (`core.robustness.target_check`: each one-at-a-time row at most 2x the nominal RMSE and below
  the PID's, mass x4 without `osc` or `stop`, Monte Carlo p95 at most 2x nominal) and names the
  ones not met.
* `--model-file plant.yaml` (a model file, e.g. from `pneumatic identify`) is the design model of
  every case, so the study measures robustness around an identified model.
* The BSMC's design model takes the online flow-gain and Coulomb friction estimates and the valve
  law chosen online (below; on by default, as in the nodes; `--no-friction-adaptation`: no friction
  estimate; `--no-law-selection`: the model's own valve law; `--no-adaptation`:
  neither, the model's own values); `--cluster`,
  `--checkpoint` and `--chunk-size` run the sweep on a Dask cluster and resume it
  (docs/RESULTS.md, "Sweeps on a cluster"; the same result to the bit).
* Progress goes to stderr (`--quiet` drops it); `--json` has every figure, the draws and every
  Monte Carlo run; `--plot` draws RMSE against each factor. Bad input (unknown case, controller
  or preset, a bad envelope file, out-of-range numbers) gets one line on stderr and exit status 2.

STUDY
run "${PN[@]}" robustness --help
cat <<'FLAGS'

### Flags (a run with any of them is *unstable*)

| flag | definition | constant (`core/robustness.py`, `core/simulate.py`) |
|---|---|---|
| `osc` | sustained oscillation: in every 1 s window of the second half of the run, the tracking error swings from above +1 mm to below -1 mm and back at least once per second (each crossing of the +-1 mm band is half a cycle; motion inside the band counts nothing). A transient after a step or a load change leaves some window quiet; a limit cycle (stick-slip hunting, a loop at its gain margin) does not. | `OSCILLATION_AMPLITUDE` = 1 mm, `OSCILLATION_WINDOW` = 1 s, `OSCILLATION_FLAG_HZ` = 1 Hz |
| `stop` | end-stop contact: the true piston position within 1 mm of an end stop at a sample instant | `END_STOP_FLAG_M` = 1 mm |
| `sat` | the valve command at +-u_max in more than 5 % of the samples | `SATURATION_FLAG` = 0.05 |

The batch kernel computes `oscillation_hz` (the fewest cycles per second over the windows) and
`end_stop_margin_m` (the smallest distance of the true piston from a stop) with the other
metrics, so the flags cost nothing extra; `simulate` reports the same two metrics.

### Factors and envelope files

| factor | unit | what changes in the true plant | default one-at-a-time values | default Monte Carlo range |
|---|---|---|---|---|
| `mass` | x the case's | moving mass (payload) | 0.5, 2, 4 | 0.5 .. 2 |
| `supply_pressure` | MPa gauge | supply regulator setting (replaces the case's) | 3, 4, 5 | 3 .. 5 |
| `sonic_conductance` | x | valve flow capacity (ISO 6358 C) | 0.7, 1.3 | 0.7 .. 1.3 |
| `friction` | x | Coulomb and static friction together (seals) | 2, 3 | 1 .. 3 |
| `viscous_friction` | x | viscous friction b_p | 2 | 1 .. 2 |
| `valve_frequency` | Hz | spool natural frequency (80 Hz nominal) | 40 | 40 .. 80 |
| `load_step` | N | a load step added from half the run on | 200 | 0 .. 200 |
| `encoder_coarser` | x | encoder resolution divided by this (x4: 0.508 mm a count) | 4 | 1 .. 4 |
| `pressure_noise` | x | pressure-sensor noise (2 kPa nominal) | 10 | 1 .. 10 |

The defaults are `core.robustness.DEFAULT_ENVELOPE`; the header of the Monte Carlo table in each
block below prints the ranges the run used. Mass x4 is a stress row (one at a time only): the
Monte Carlo draws the plants a commissioning would meet, with every factor at once. Your own
envelope, in YAML (values in each factor's unit; a section left out is empty):

```yaml
one_at_a_time:
  mass: [0.5, 2, 4]
  supply_pressure: [3, 5]
monte_carlo:
  mass: [0.8, 1.5]
  friction: [1, 2]
```

## The defaults: the supply measured, the flow gain and the friction estimated

The `200hz` presets of both controllers (tuned for the nominal plant and the envelope together,
below; the BSMC's with its friction feedforward, docs/RESULTS.md), the design model nominal with
its supply measured and, for the BSMC, its flow gain and Coulomb friction estimated online (the
defaults of the nodes and of the study):

FLAGS
study --monte-carlo $MC ${SHORT[@]+"${SHORT[@]}"} --plot $figdir/robustness_default.png
cat <<READ1

![RMSE against each factor, default presets](${fig}/robustness_default.png)

How to read it: "x nominal" is the price of the changed plant for that controller, "bsmc/pid"
whether the BSMC is still the better of the two on it. The ESO lumps additive forces well (load
step, viscous friction, a slower valve, a coarser encoder, pressure noise): those rows stay near
the nominal RMSE. What it lumps badly is an error in the input gain \`R3\` of Eq. (10), the valve's
flow gain above all (the conductance rows: the online estimate takes most of it out, the last
section compares the study without it), and friction that is not the design model's: the
friction feedforward pushes with the Coulomb friction of the model at each reversal, so a plant
with 2 or 3 times as much is left with the rest of each impulse (the online friction estimate,
below, brings cases 1 and 4 to what a model told the true friction gives, and learns nothing in
cases 2 and 3, whose motion is too slow or too brief for it). The BSMC's nominal RMSE is low (cases 1
and 4: the feedforward), so these ratios are larger than the millimetres alone would suggest:
compare the RMSE columns with the PID's. The PID of case 3 is flagged \`osc\` even on the nominal plant:
it hunts on each plateau, stick-slip against its integrator
(\`test_robustness.py::test_flags_of_real_runs\`).

## Without a supply sensor (\`--no-measured-supply\`)

The same study with the design model's supply pressure its own (4 MPa gauge for cases 1-3, 3 MPa
for case 4), as on a bench without a supply sensor. Compare the supply rows and the Monte Carlo
with the block above: a supply below the model's lowers the true \`R3\`, the input-gain error of
the next section; the design model takes a supply of at least 1.05x the higher measured chamber
pressure (\`model.SUPPLY_FLOOR\`), so a supply above the model's never makes it believe that a
chamber cannot be filled.

READ1
study --monte-carlo $MC --no-measured-supply --quiet ${SHORT[@]+"${SHORT[@]}"}
cat <<'WHY'

## Why the BSMC loses under an input-gain error (measured)

`bench/robust_why.py` runs one case once per row with the design model nominal, its supply assumed
(`measured_supply=False`: a model without a supply sensor, so that the supply rows are input-gain
errors) and its flow gain its own (no online estimate: the error as the ESO alone meets it), and prints what the observer is up against: the true plant's `R3` over the model's (both
branches of the valve), the share of samples with a chamber above the model's supply, the RMS of
the lumped disturbance the ESO must follow, the peak of the error's spectrum next to the true
plant's pneumatic natural frequency, and the RMSE and flags. With the `200hz-nominal` gains
(tuned for the nominal plant only):

WHY
run "${PY[@]}" bench/robust_why.py --preset 200hz-nominal
cat <<'WHY2'

1. **`R3` wrong against `R1`** (supply 3 MPa, conductance x0.7: the `R3` ratio below 1). In steady
   motion the law's valve opening balances the pneumatic spring, `R3 u ~ -R1 v`, so the error
   `(R3_true - R3_model) u` is a disturbance proportional to the command, which flips sign with
   the command at every velocity reversal: the lumped disturbance (`xi RMS`) grows several-fold
   over the nominal row's, and the observer, lagging it, leaves an error after each reversal (the
   error's spectrum peaks at the reference's frequency). A mass error does not do this: it scales
   `R1`, `R2` and `R3` together, so the spring compensation stays exact.
2. **The loop gain** (mass x0.5: `R3` 2x the model's). The observer's estimate of `(k - 1) b0 u`
   comes one sample late, so the law's correction is `u_k = ... - (k - 1) u_(k-1)`, at its
   stability limit for `k = 2`: a sustained oscillation far above the reference's frequency. At
   mass x4 (`k` = 0.25) the loop is four times slower than designed and cannot damp the heavier
   plant's pneumatic resonance (the natural-frequency column): the error oscillates near it.
3. **A supply above the model's** (supply 5 MPa): a chamber sits above the model's supply in most
   samples; the supply floor of the design model keeps the fill edge in `R3`, so the row stays
   near nominal.

With the robust `200hz` gains (a lower observer bandwidth, below) the command-proportional
disturbance is followed more slowly still, and the mass rows are damped:

WHY2
run "${PY[@]}" bench/robust_why.py
cat <<'WHY3'

Case 4 runs at 3 MPa (its nominal supply, the model's): the heavier plant's pneumatic resonance is
lower still than in case 1, which is where mass x4 is hardest to damp:

WHY3
run "${PY[@]}" bench/robust_why.py --case 4
cat <<'MEANS'

## The means compared

Each row of `bench/robust_means.py` is the mismatch study (the rows the targets name and a Monte
Carlo of joint draws) with a different design model, for one pair of gain presets: the model as
designed, its supply assumed (`measured_supply=False`); the supply measured (what the supply
sensor in `measurement` gives the nodes); the supply measured and the flow gain estimated online
(the study's and the nodes' default); the input gain overestimated by 1.25x or
1.5x (the valve conductance of the model scaled, so `R3` and the observer's `b0`: a conservative
`b0` with the ESO absorbing `(b - b0) u`); and the true plant (matched: the bound that
identification approaches). Every row but the default's runs without the online estimate. "targets met" counts the BSMC's robustness targets
(`core.robustness.target_check`). The presets
tuned for the nominal plant, then the default (robust) ones:

MEANS
run_stdout "${PY[@]}" bench/robust_means.py --bsmc-preset 200hz-nominal --pid-preset 200hz-nominal --monte-carlo $MEANS_MC
run_stdout "${PY[@]}" bench/robust_means.py --monte-carlo $MEANS_MC
cat <<'MEANS2'

What each means does (compare the rows):

* **A measured supply pressure** (the default: `measurement` carries the supply pressure, and the
  design model of `eso_node`, `controller_node` and the offline loop takes it): removes the
  supply rows' input-gain error. Its cost: with the true supply the loop has its designed gain,
  where an assumed higher supply had overestimated `R3`, lowered the loop gain and damped
  stick-slip hunting; a few Monte Carlo plants with a low supply and high friction then end in a
  friction limit cycle of about +-1 mm, flagged `osc`.
* **The online flow-gain estimate** (the default row): removes most of the conductance rows'
  input-gain error (compare it with the row above it); on the nominal plant it costs 0.01-0.02 mm
  in cases 1 and 4, whose loop with the friction feedforward is sensitive to the input gain.
* **A conservative input gain** (`b0` = 1.25 or 1.5 `R3`): removes oscillations at mass x0.5 and
  mass x4 with the nominal presets, at a multiple of the nominal RMSE; the BSMC then loses to the
  PID in rows it had won. Not used.
* **Robust tuning** (`pneumatic tune --robust`: the `200hz` presets): the gains and the observer
  bandwidth chosen for the nominal plant and the envelope together (below). It damps the mass
  rows and the unstable Monte Carlo runs, and makes the command-proportional disturbance worse.
* **Knowing the plant** (matched): friction x3 stays above 2x even then, although the matched
  model's Coulomb friction is what the feedforward pushes with: the error is made at the
  friction reversals, 3x larger impulses that the observer follows with its bandwidth, a
  disturbance and not a model error; the Monte Carlo's joint draws include a coarser encoder,
  more pressure noise, higher friction and load steps, which raise the RMSE whatever the model
  knows.

## The presets tuned for the nominal plant, for contrast

The `200hz-nominal` presets of both controllers (tuned for the nominal plant only, on time and one
sample late; docs/RESULTS.md), the same design model (the supply measured):

MEANS2
study --bsmc-preset 200hz-nominal --pid-preset 200hz-nominal --monte-carlo $MC ${SHORT[@]+"${SHORT[@]}"} --plot $figdir/robustness_nominal_presets.png
cat <<DESIGN

![RMSE against each factor, presets tuned for the nominal plant](${fig}/robustness_nominal_presets.png)

## The chosen design, and why

* The design model takes a supply of at least 1.05x the higher measured chamber pressure
  (\`model.SUPPLY_FLOOR\`).
* The design model's supply pressure is the measured one (\`measurement\`'s \`supply_pressure\`;
  \`core/supply.py\`): taken when finite and within 0.2-10 MPa absolute, else dropped and counted
  (\`supply_missing\`, \`supply_implausible\` in the node's drop counts and \`/diagnostics\`) with the
  last good value kept; the model's entry moves only when the measurement differs from it by more
  than 10 kPa (0.25 % of 4 MPa: sensor noise does not move it), then to the measured value exactly
  (one write into the kernels' parameter vector, nothing rebuilt at 200 Hz), so a lockstep graph
  run equals \`pneumatic simulate\` with the same plant (\`test/ros/test_ros_lockstep.py\`, a plant at
  3 MPa under the 4 MPa model). \`measured_supply:=false\` (\`--no-measured-supply\`) for a bench
  without a supply sensor.
* \`200hz\` presets tuned by \`pneumatic tune {bsmc,pid} --cases 1,2,3,4 --robust --samples 300
  --refine 100\` (docs/RESULTS.md): the objective per case and latency is 0.5 x the RMSE on the
  nominal plant + 0.5 x the mean RMSE over nine one-at-a-time plants of the targets (mass x0.5,
  x2, x4, supply 3 and 5 MPa, conductance x0.7 and x1.3, friction x3, valve 40 Hz) and three
  joint draws, design model nominal, on time and one sample late (\`tuning.RobustObjective\`). Both
  controllers get the same envelope, objective and budget.
* \`200hz-nominal\` (both controllers, tuned for the nominal plant only) is for a design model
  that is right: with a model file from \`pneumatic identify\`, or a cylinder that matches the
  datasheet, its nominal RMSE is lower (compare the nominal rows of the two studies above).

Why the robust presets are the default: on a cylinder whose payload is not the datasheet's, the
nominal design oscillates (mass x0.5) or hits the end stops (mass x4), and more of its Monte Carlo
runs are unstable (compare the two studies above). The robust design's price is accuracy when the
valve's flow gain is off (valve size, conductance x0.7 or x1.3). A wrong payload can break
hardware; a wrong flow gain costs millimetres, and commissioning (\`pneumatic identify\`, or the
online estimate below, on by default) removes most of it; the supply regulator's setting is measured. The
one-sample-late margin is kept (docs/RESULTS.md, last column of the comparison).

## The robustness targets: what is met, what is not, and why

The last line of each study block counts the targets met and names each one not met, with its
figure. No design compared here meets them all (the means compared, above). The reasons, for the
targets that the default presets can miss:

| target | measured reason | what removes it |
|---|---|---|
| conductance x0.7 / x1.3 | the command-proportional disturbance of an input-gain error (\`robust_why.py\`); no sensor sees the valve's flow gain | the online flow-gain estimate (on by default, below) or identification; the RMSE with it includes the start, before the estimate is within 10 % of the truth (0.4 s in case 1, below) |
| friction x2, x3 | 2x or 3x larger friction impulses at every reversal than the feedforward expects, the rest followed at the observer's bandwidth; even with the true friction in the model the impulses are 2x or 3x larger, and so is what the observer must follow | the online Coulomb friction estimate (on by default, below) brings cases 1 and 4 within 12 % of the RMSE with the true friction in the model, which is itself above 2x nominal at x2 and x3 (\`bench/robust_friction.py\`); cases 2 and 3 move too slowly or too briefly for it |
| the \`paper\` valve law, <= 2x nominal per case (not in the study: its one-at-a-time rows scale the plant's own law) | a flow whose pressure dependence is not the model's; no factor removes it | the valve law chosen online (on by default, below): table 1 of \`robust_adaptation.py\`, column "x nominal" with adaptation, gives each case's ratio (case 4 the closest to 2x) |
| mass x4 (\`osc\` or \`stop\`) | the heavier plant's pneumatic resonance, lowest at case 4's 3 MPa (\`robust_why.py --case 4\`) | an identified mass (matched model) |
| Monte Carlo p95 <= 2x nominal | the joint draws combine flow-gain errors with sensor and friction changes that raise the RMSE even for a model that knows the plant | only in part: compare the matched row of \`robust_means.py\` |

The nominal goal (the reduction of the average RMSE over cases 1-4 against the PID, and the
BSMC ahead with every command one sample late) is \`pneumatic compare\`'s, in docs/RESULTS.md.

## Online flow-gain estimation (on by default; \`--no-adaptation\`)

The valve's flow gain is the parameter a bench knows least, and it is the input gain \`R3\` of
Eq. (10) (the conductance rows above). \`pneumatic_control/core/adaptation.py\` estimates a factor
\`theta\` on the design model's valve conductance (the \`paper\` law's \`g\`) from what a bench
measures, and writes it into the design model each sample (\`DesignModel.set_flow_gain\`), so every
mass-flow term of the model, and \`R3\`, scale by \`theta\`.

What it fits, per sample interval (previous to new measurement):

* the chamber law integrated over the interval, \`V1/n ln(p1_b/p1_a) + A1 (y_b - y_a)\` (chamber 2
  with \`-A2\`), against the model's volume flow at the interval's mean pressures and the measured
  supply times the mean spool opening (the held voltage through the model's spool dynamics, which
  lag the command by a good part of the 5 ms sample); no derivative of a measurement is taken;
* the two chamber rows weighted by their stiffness \`b_i A_i / V_i\` into one (\`rows: force\`, the
  default): the combination that is \`R3 u\`, so \`theta\` fits the input gain the controller
  divides by. One row per chamber (\`rows: chambers\`) fits the same factor on a gas-law plant, but
  on the \`paper\` valve law the chambers disagree and their compromise is a poor \`R3\`;
* scalar recursive least squares, forgetting \`FORGETTING\` per sample, covariance
  \`COVARIANCE_INIT\` at reset and at most \`COVARIANCE_MAX\`, the estimate projected onto
  \`THETA_BOUNDS\` and moved at most \`RATE_MAX\` per second. It learns nothing (estimate and
  covariance frozen, the reason kept) on a 0 V command (watchdog, e-stop, hold), a spool under
  \`OPENING_MIN\` open or crossing its centre (the leakage, not in the model, dominates), a
  saturated command, the piston within \`END_STOP_MARGIN\` of an end stop, implausible pressures
  (the constants of \`core/adaptation.py\`);
* the valve law (\`law_selection\`, on by default; \`--no-law-selection\`, node parameter
  \`valve_law_selection\`): a factor scales a law, it cannot turn one pressure dependence into
  another. A second least squares fits a factor on the other law (\`gas\`: ISO 6358, choked;
  \`paper\`: an orifice, \`g sqrt(dp)\`, Eqs. 4-9) from the same measured left sides. Both laws'
  rows are summed over blocks of \`LAW_BLOCK\` = 10 samples that both fit (over consecutive
  samples the logarithms of the pressures telescope, so a block has the noise of about two
  samples and the flow of ten; a skipped sample leaves the block open) into
  forgetting sums, from which the misfit of each law is what its best single factor leaves of the
  blocks' flow (\`1 - r^2\`, whatever the factor). When the other law's misfit is below
  \`LAW_RATIO\` = 0.4 times the law in use's, after \`LAW_SAMPLES_MIN\` = 5 blocks, the design model
  takes the other law with its factor (\`DesignModel.set_valve_law\`; only the valve's flows
  change, not the chamber modulus or the force balance). On the gas plant the smallest ratio of
  the two misfits over a run was 1.7 (case 4, a valve 2.5x the model's) to 130, on the \`paper\`
  plant it ends at 0.00-0.01 (the constants' comments, \`core/adaptation.py\`).

In the offline loop the estimate enters after each observer update: the observer's prediction
over an interval and the controller at its end use the estimate of the measurements so far.
\`FlowGainEstimator\` (the same kernel) fed the offline run's measurements reproduces the offline
estimate sample for sample (test_adaptation.py).

### Without and with, its settings, convergence, cost

\`bench/robust_adaptation.py\` runs the BSMC without and with the estimate on the plants it is
for (the conductance rows and the \`paper\` valve law: a flow that goes as \`sqrt(dp)\` where the
model's ISO 6358 law is choked), then the estimator's other settings, the convergence on case 1
(the plot), what it costs, and what the valve law's choice does on the study's plants:

DESIGN
run "${PY[@]}" bench/robust_adaptation.py ${SHORT[@]+"${SHORT[@]}"} --repeat $REPEAT --plot $figdir/flow_gain_convergence.png
cat <<ADAPT

![flow-gain estimate and tracking error, case 1, conductance x0.7 and x1.3, the paper valve law](${fig}/flow_gain_convergence.png)

How to read it:

* conductance x0.7 and x1.3: the estimate ends near the true factor, and the BSMC is back near its
  nominal RMSE and below the PID; the RMSE includes the start, before the estimate is within
  10 % of the truth (table 3);
* nominal: the estimate stays within a few per cent of 1 on the plant the model describes; with
  the friction feedforward the loop is sensitive to the input gain (docs/RESULTS.md, the
  feedforward's table 3), so that wander costs a little on the exact model (cases 1 and 4) and
  the estimate pays for itself as soon as the valve is a few per cent off;
* case 2 (two slow ramps: the valve hardly opens) learns little or nothing: almost every sample is
  gated as a closed valve or 0 V;
* the \`paper\` valve law: with the law kept (table 2, \`law_selection: false\`) the factor alone
  improves it but stays well above nominal, since a single factor cannot turn one pressure
  dependence into the other; the law selection takes the \`paper\` law after 0.65 s in case 1
  (table 3) and brings cases 1, 3 and 4 near the design model set to the \`paper\` law from the
  start (table 2, last column). Case 2 (the valve hardly opens) fills no block and keeps the gas
  law. On the plants with the model's own law it never switched with the supply measured: every
  other row of tables 1 and 2 equals the run without law selection, and so does every run of
  the study's plants in table 5 (\`test_law_selection.py\` checks this on cases 1-4, six plant
  changes each, and on 60 drawn plants). Without a supply sensor (\`--no-measured-supply\`) the
  model's supply is not the plant's, so its gas law has the wrong pressure dependence too: a few
  runs of cases 3 and 4 switch (table 5), none more than 5 % worse;
* per edge (\`rows: edges\`: one factor for each metering edge, supply -> 1, 2 -> exhaust, 1 ->
  exhaust, supply -> 2, each learnt only while its edge is open; no law selection) does not close
  the \`paper\` law's gap and converges more slowly on the conductance rows, because each edge
  waits for its direction. The default stays one weighted row;
* a covariance floor (\`covariance_min\`) follows a changing valve faster but lets the estimate
  follow noise; change detection (\`change_threshold\`: the covariance goes back to its initial
  value when the estimate's recent error exceeds the threshold) follows a step in the valve
  faster, but chases the \`paper\` law's state-dependent error. Both are off by default
  (\`COVARIANCE_MIN\`, \`CHANGE_THRESHOLD\` = 0);
* cost: the estimator runs inside the compiled loop (the same kernel the nodes call); the cost
  table gives the share on one run and on a batch.

Held at mid-stroke for 60 s on a x0.7 valve the estimate hardly moves (test_adaptation.py: the
valve stays under \`OPENING_MIN\` open and nothing is learnt). In these tables "with" is the
default, both estimates and the valve law chosen; the friction estimate alone is the next section's. The study of the
first block without either estimate (\`--no-adaptation\`; compare row by row):

ADAPT
study --monte-carlo $MC --no-adaptation --quiet ${SHORT[@]+"${SHORT[@]}"}
cat <<'NODES'

Without the estimate the conductance rows and the Monte Carlo's tail are several times worse;
with it (first block) what stays above 2x nominal has the reasons of the targets table above
(friction is x1-3 in the envelope, and in case 2 the valve hardly opens, so little is learnt).

### The nodes and a valve that changes while running

`eso_node` and `controller_node` take a parameter `adaptation` (default true; `pneumatic run
--no-adaptation` clears both). Each holds its own design model and runs the same rule on the same
measurements: `eso_node` after the observer update, `controller_node` before the BSMC, both from
the interval that ended at the measurement, so both models carry the same estimate. A first
sample, a gap or a restart (for `controller_node`: any answered sample not one period after the
previous one) keeps the estimate and starts a new interval; the observer's divergence reset
leaves it (the controller cannot see that reset). The tasks `observer` and `control` on
`/diagnostics` report the estimate, what the last sample did (updated, or which gate froze it),
the updates, the frozen samples and the covariance, and, with the valve law chosen online
(parameter `valve_law_selection`, default true; `pneumatic run --no-law-selection`), `valve law
in use` (`gas` or `paper`) and `valve law switches`; both halves switch at the same sample (the
same kernel on the same measurements; `test_law_selection.py` runs the stack's halves against
each other). Every `controller/diagnostics` message of a
BSMC with adaptation on ends with the labels `flow_gain` (no unit) and `coulomb_friction` (N):
the flow-gain factor and the Coulomb friction the command of that sample used, so a recording
(and `pneumatic simulate --record`) carries both estimates sample for sample, and `pneumatic
analyze BAG --plot FILE` draws the first over the valve voltage (right axis) and the second in
the force panel. Lockstep with adaptation on equals the offline loop: test_ros_lockstep.py runs a
valve 0.7x the model's (plant fault `flow_gain@0:0.7`) for 3 s of case 1, four processes and
composed; RMSE within 1e-9 m, every sample within 1e-6, the recorded `flow_gain` equal to the
offline estimate within 1e-9 and `coulomb_friction` within 1e-6 N.

The plant fault `flow_gain@TIME:FACTOR` scales the valve's conductance (and the `paper` law's
gain) from `TIME` on, a filter clogging. The ROS graph on simulated time (`--lockstep`, so the run
is as deterministic as the offline loop and as fast as the machine allows), without the estimate
and with it (the default):

NODES
run scripts/isolated "${PN[@]}" run --case 1 --duration $FAULT_S --fault flow_gain@5:0.7 --lockstep --no-adaptation
run scripts/isolated "${PN[@]}" run --case 1 --duration $FAULT_S --fault flow_gain@5:0.7 --lockstep
cat <<'IDENT'

After the step the estimate follows at the pace the forgetting sets (a memory of
`1 / (1 - FORGETTING)` samples), since the covariance has shrunk over the converged data before
it; the covariance floor or change detection (above) follows faster at their costs.

## Online Coulomb friction estimation (on by default with adaptation; `--no-friction-adaptation`)

The BSMC's friction feedforward pushes with the design model's Coulomb friction at each reversal
of the reference (docs/RESULTS.md, the feedforward's section); seals that rub harder or softer
than the datasheet's leave the difference to the observer. `pneumatic_control/core/adaptation.py`
(`friction_update`, the same kernel offline and in both nodes) estimates that Coulomb friction
from the force balance of Eq. (1), with the measured pressures and the observer's velocity and
acceleration: the lumped force `F_L = p1 A1 - p2 A2 - m a_hat - b v_hat` (the estimate's
`disturbance_force`) is the friction, `F_c sign(v)`, plus whatever is constant (the load).

* One forgetting mean of `F_L` per direction of motion (`FRICTION_FORGETTING` per sample, a
  memory of 1000 samples), each updated only while the piston moves that way;
  `F_c = (mean_out - mean_in) / 2`. One least-squares fit of `F_c sign(v) + F_0` cannot tell
  friction from load during a long stroke one way, and its forgetting lets the two drift apart;
  the two means keep each direction until the piston comes back. Until each direction has
  `FRICTION_SAMPLES_MIN` samples the model's value stays.
* A sample counts only while the piston slides: a voltage applied (no watchdog trip, e-stop or
  hold), plausible pressures, away from the end stops, the observer's speed at least
  `FRICTION_VELOCITY_MIN` = 0.03 m/s (above the Stribeck region, where the friction is between
  the static and the Coulomb value: at 0.01 m/s case 2's 20 mm/s ramps taught a value 3 % high and
  cost its nominal RMSE 4 %), the encoder's displacement over the last `FRICTION_WINDOW` samples
  in the same direction and at least that fast (a sticking piston's force is anywhere within its
  static friction while the observer's velocity lags: without this gate case 2 with friction x3
  learnt 28 N of the true 120 N), and the observer's acceleration at most
  `FRICTION_ACCELERATION_MAX` (its lag and any mass error enter as `m (a - a_hat)`).
* The estimate is projected onto `FRICTION_BOUNDS` (0.25-5x the model's value) and moves at most
  `FRICTION_RATE_MAX` times the model's value per second. Only the feedforward reads it; the
  observer does not. A viscous friction unlike the model's biases it (the means then differ by
  twice the viscous error times the mean speed): case 1 viscous x2 costs 1.27x nominal with it,
  1.16x without (first and last blocks).

`bench/robust_friction.py` runs the BSMC without the friction estimate, with it (the default)
and with the true friction written into the design model, on plants whose Coulomb and static
friction are scaled together, and plots the estimate on case 1:

IDENT
run "${PY[@]}" bench/robust_friction.py ${SHORT[@]+"${SHORT[@]}"} --plot $figdir/friction_convergence.png
cat <<FRICTION

![Coulomb friction estimate and tracking error, case 1](${fig}/friction_convergence.png)

How to read it: in cases 1 and 4 (0.25 Hz sine) the estimate is within 10 % of the truth about
1.5 s after the start (both directions seen once) and ends within 1 %; the RMSE is then within
12 % of the run with the true friction in the model, which is the most an estimate of the
friction can give. What stays above nominal at x2 and x3 is that run's own price: twice or three
times the friction impulse at each reversal. At x0.5 the feedforward without the estimate pushes
against friction that is not there. Case 2's ramps (20 mm/s) stay under the velocity gate and
case 3's steps are too brief and accelerate too hard: the estimate never moves there, so those
rows are the model's. The nodes take a parameter \`friction_adaptation\` (default true, under
\`adaptation\`; \`pneumatic run --no-friction-adaptation\`), report \`coulomb friction estimate
(N)\`, \`coulomb friction last sample\` (\`updated\` or the gate that skipped it) and \`coulomb
friction updates\` on \`/diagnostics\`, and record the value in \`controller/diagnostics\` (above).
The study of the first block with the flow gain estimated alone (\`--no-friction-adaptation\`;
compare the friction rows and the Monte Carlo):

FRICTION
study --monte-carlo $MC --no-friction-adaptation --quiet ${SHORT[@]+"${SHORT[@]}"}
cat <<'IDENT'

## Identification

A servo-pneumatic drive is commissioned on the cylinder it is mounted on: it runs an excitation,
records it, and fits its model to the recording. The same steps here:

```sh
pneumatic run --case ident --record bags/ident         # the live ROS graph (the drive at commissioning)
pneumatic simulate --case ident --record bags/ident    # or the same run offline: a bag laid out alike
pneumatic identify bags/ident --out plant.yaml --plot fit.png
pneumatic simulate --case 1 --model-file plant.yaml    # BSMC + ESO with the identified design model
pneumatic tune bsmc --model-file plant.yaml            # gains tuned with it as the design model
pneumatic robustness --model-file plant.yaml           # the study with it as the design model
ros2 run pneumatic_control controller_node --ros-args -p model_file:=plant.yaml   # likewise eso_node
```

`pneumatic run --model-file plant.yaml` gives the file to both nodes and records its parameters in
the bag, so `pneumatic analyze --rerun-observer` rebuilds the observer with it.

### The excitation: case `ident`

* Reference (`trajectories.ident`): seven moves, one every 1.5 s, each a 0.5 s septic smoothstep,
  to 0.08, -0.08, 0.2, -0.12, 0.12, -0.2 and 0 m; then a 30 mm chirp from 0.3 to 4 Hz over 15 s
  (faded in and out over 1 s); 28 s in all, within +-200 mm of the +-250 mm stroke. The moves give
  large accelerations (force balance: mass) and full-stroke volume changes; the chirp gives
  frequency content and many valve reversals.
* Controller: the PID preset `ident`, a proportional controller of 40 V/m (no integrator to wind up
  against friction, no derivative of the encoder steps). Its crossover is near 2 Hz, below the
  pneumatic resonance of the heaviest plant of the study's envelope, so it needs no model and is
  safe on a cylinder that is not known yet: `test/pneumatic_control/core/test_identify.py` runs it
  on mass x0.5 and x4, supply 3 and 5 MPa, conductance x0.7 and x1.3, friction x3, a 40 Hz valve and
  mass x4 with 5 MPa and conductance x1.3 at once; every run stays within 90 % of the half stroke,
  never saturates the valve, and is at rest (under 10 mm/s) in its last second. It tracks loosely,
  which does not matter here.
IDENT
echo "* Why a dedicated run: an ordinary one does not excite the mass. From the 10 s reference bag of"
echo "  case 1 (0.25 Hz sine, \`make reference-bags\`), \`pneumatic identify bags/case1_bsmc_10s\`"
"${PY[@]}" -c "from test.docs_check import _case1_mass as f; m = f(); print(f\"  {'gives'} {m['m']} kg with a standard error of {m['s']} kg ({m['r']} %), reported as not identifiable:\")"
echo "  the block below (the friction, conductance and supply come out close to the base model's)."
echo
run "${PN[@]}" identify bags/case1_bsmc_10s
cat <<'FIT'

### What is fitted, and how (`pneumatic_control/core/identify.py`)

Taken as known, from the base model (`--base`: a plant preset, `case:NAME` or a model file;
default the bag's case): the geometry (bore, rod, stroke), the gas constants, the valve's dynamics
(natural frequency, damping) and the shape of its flow law (critical pressure ratio, leakage).
Fitted: mass `m`, viscous friction `b_p`, Coulomb friction `F_c`, a constant load `F_L`, sonic
conductance `C`, supply pressure `p_s` and the dead volumes `V_d1`, `V_d2`. The input is the
`measurement` topic alone (position, both chamber pressures, the voltage the plant held), split
into uniformly sampled stretches at any gap in the stamps (`pneumatic_control/bag/segments.py`).

1. **Force balance** on the measured pressures: `p1 A1 - p2 A2 - p_atm (A1 - A2) = m y'' + b_p y' +
   F_c sign(y') + F_L`. Both sides are convolved with a smooth kernel `h ~ (1 - (tau/T)^2)^4`
   (`T` = 60 ms). By parts `h * y'' = h'' * y`, so the filtered acceleration is a weighted sum of
   the position samples: the 0.127 mm encoder steps are never differenced. The sampled kernel
   derivatives are corrected so that the sums are exact for quadratics (without it, `sum h''` is
   off by about 1e-3 of its scale: an acceleration bias proportional to the position). Windows in
   which the speed drops below 0.05 m/s (a reversal, sticking, the Stribeck peak) or that come
   within 20 mm of an end stop are left out. Linear least squares in `(m, b_p, F_c, F_L)`.
2. **Chamber flow**: `V_i dp_i / n + p_i dV_i = R T qm_i dt` (polytropic chambers, `n = kappa`),
   summed over 0.1 s windows. The spool position comes from the held voltage through the valve
   model; `qm` is the plant's own ISO 6358 law, linear in `C`. For a given `p_s` the unknowns
   `(V_d1, V_d2, C)` are linear; `p_s` is found by a bounded one-dimensional search on the
   residual (separable least squares). The exhausting edges (independent of `p_s`) fix `C`, the
   filling ones `p_s`. `--supply-pressure PA` fixes `p_s` when a supply sensor measures it.
3. **Uncertainty**: standard errors from the residuals (heteroscedasticity-robust, with a lag-1
   Newey-West term for the overlapping force windows) and the condition number of the column-scaled
   regressors, both in the report. A value whose relative standard error exceeds 5 %
   (`--max-rel-std`) is printed but not adopted: the model keeps the base value. That is the usual
   fate of `V_d1`: the cap chamber's pressure stays high throughout (area ratio 2.5, closed-centre
   valve), so its pressure changes, the only trace of its dead volume, are small (the relative
   standard errors in table A below). The static friction is not fitted; it is scaled with `F_c`
   by the base's ratio.

The report gives, for both regressions, the windows used, the residual RMS (N; J) and its share of
the signal, and the condition number, then every parameter with its standard error, unit and base
value (and the truth and error % when the bag comes from `pneumatic simulate`, which stores the
simulated plant). `--plot` draws measured against predicted for the force balance and each
chamber, over time and as a scatter. `--json` gives the exact figures. Bad input is one line on
stderr: exit status 2 for options and for a bag without a run to identify from (too short, no
motion), 1 for a bag that cannot be read.

### Model files (`pneumatic_control/core/model_file.py`)

YAML, SI units: `format: pneumatic_control.model/1`, `base:` (a preset or `case:NAME`, for the
fields not given), `parameters:` (PlantParams field names), and an optional free-form
`identification:` record (bag, date, options, fit). `pneumatic identify --out` writes every field,
each with its unit and a note (identified with its standard error, or kept and why). Reading
refuses an unknown key (naming the nearest known one), a key given twice, a value of the wrong type,
a non-finite value, a value outside its range (every numeric field has one, with its unit) and
inconsistent fields (a rod wider than the bore), each in one line that starts with the file name.

### Acceptance on changed plants

For each changed plant (mass x4; supply 5 MPa; conductance x0.7; all three at once)
`bench/bench_ident.py` runs the project's commands: `pneumatic simulate --case ident --plant-set
... --record DIR`, then `pneumatic identify DIR --out DIR.yaml` (table A: each parameter against
the simulated plant; acceptance: within 10 % for each adopted one), and `pneumatic simulate --case
C --controller bsmc --plant-set ... [--model-file M]` on the cases with the nominal design model,
the identified one and the true one (table B; acceptance: identified / matched at most 1.5). Each
case is identified on its own plant (its supply and load, plus the change): a drive is
commissioned at the supply it runs with, so for case 4 "supply 5 MPa" replaces its 3 MPa.
`--live` adds one identification run over the ROS graph in real time (`pneumatic run --case
ident --record DIR`, nominal plant; the late commands and stalls of a loaded host are in its
line: the `measurement` topic reports the voltage the plant actually held, so late commands do
not bias the fit).

FIT
run scripts/isolated "${PY[@]}" bench/bench_ident.py --cases $IDENT_CASES --live --out-dir $work/bench_ident
cat <<'REFUSE'

### Limits

* The simulated plant has the structure the fit assumes (ISO 6358 edges, polytropic chambers,
  Coulomb and viscous friction), so the fit here is close to exact. A real cylinder adds heat
  exchange (an index between 1 and 1.4), valve flow curves that are not a scaled ISO 6358 edge,
  seal friction that grows with pressure, and sensor offsets; its residuals will be larger than
  those above, and the report's residuals and standard errors are the check.
* The valve's natural frequency and damping, the flow law's critical ratio and leakage, the
  polytropic index and the geometry are taken from the base model, not fitted.
* `V_d1` needs pressure swings in the cap chamber that this plant and excitation do not produce;
  the design model's `R1` depends on it only near the retracted end, and the base value is kept.

## Commissioning that says no

`pneumatic identify` checks its own fit (`core/identify.py`, `quality_reasons`) and refuses to
adopt anything when the run cannot carry it: fewer than 30 force-balance or 100 chamber-flow
windows, either fit leaving more than 10 % of its signal unexplained (the model's form does not
describe the plant), the position within 1 mm of an end stop anywhere in the run (the
excitation hit a stop), a fitted or given supply outside 0.2-10 MPa absolute. A refused fit keeps
the base model (`IdentResult.refused` says why, every estimate is marked not adopted), writes no
model file and exits 2 with the reasons; `--json` carries `accepted` and `refused`. The forces
(load, Coulomb friction) go through the uncertainty check like every other parameter, with an
absolute floor because a force can be 0: adopted when the standard error is within 5 % of the
value or within 5 N. The `ident` run (seed 0) on a valve 10x and 5x the model's, and on the
`paper` valve law (each plant accepted in the acceptance above is accepted):

REFUSE
for f in 10 5; do
  run "${PN[@]}" simulate --case ident --plant-set sonic_conductance=$(cond_x $f) --record $work/valve_x$f --force
  run_rc "${PN[@]}" identify $work/valve_x$f --out $work/valve_x$f.yaml
done
run "${PN[@]}" simulate --case ident --plant-model paper --record $work/paper_law --force
run_rc "${PN[@]}" identify $work/paper_law --out $work/paper_law.yaml
cat <<'AGREE'

The online estimator and `identify` agree on the same data: test_adaptation.py feeds the `ident`
runs (PID, nothing adapting in the loop) of conductance x0.7, x1.0, x1.3, each also with mass x4
and with a 5 MPa supply, to `FlowGainEstimator` and checks that its estimate is the conductance
`identify` fits.
AGREE
} > "$tmp"
mv "$tmp" "$out"
chmod 644 "$out"
echo "wrote $out (figures in $figdir)"
