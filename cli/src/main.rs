//! `tenon`: teach robots tight-clearance assembly by deep reinforcement learning.
//!
//! This binary is the one entry point: `train` (the curriculum, learner and actors over
//! loopback Zenoh in one process), `learner`, `actor` and `monitor` (the same services as
//! processes), and `bench sim|learner|policy|transport` (one JSON line per component).

use std::path::PathBuf;

use anyhow::{Context, Result, anyhow, bail};
use clap::{Parser, Subcommand};
use sim_robot::SimConfig;

mod bench_transport;
mod bench_udp;
mod eval;
mod paper;
mod plot;
mod service;
mod tb;
mod train;

#[derive(Parser)]
#[command(
    name = "tenon",
    version,
    about = "Teach robots tight-clearance peg-in-hole assembly by deep reinforcement learning",
    long_about = "tenon implements and extends Inoue et al., \"Deep Reinforcement Learning for High \
Precision Assembly Tasks\" (IROS 2017): a robot learns to find a hole and insert a steel peg \
with 10-20 µm clearance from force/torque and position readings alone.\n\n\
Benchmarks print one JSON line each, so two commits can be compared with a diff."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Learn the search and insertion skills on the simulated cell: the paper's curriculum
    /// (search at 1 mm, search at 3 mm from those weights, insertion), with periodic greedy
    /// evaluations, writing DIR/metrics.jsonl, DIR/<stage>.safetensors, DIR/summary.json,
    /// DIR/results.md (the final evaluations against the paper's Table II) and DIR/report.md
    /// (the skills measured end to end per case as `eval` does, the case's scripted baseline
    /// beside them), both printed at the end.
    Train(Box<TrainArgs>),
    /// Measure trained skills as the paper did (Table II): per trial the greedy search from the
    /// case's start, then the greedy insertion from wherever it left the peg; writes
    /// DIR/eval-<case>.json (success with its 95 % interval, searches entered and straddled by
    /// the simulator's ground truth, times, failures by cause) and DIR/eval-<case>.md.
    Eval(Box<eval::EvalArgs>),
    /// Measure the hand-written programs learning has to beat, as `eval` measures the learned
    /// skills: a search program (`spiral`, a vendor's fixed pattern; `moment`, following the
    /// moment about the tip; `across-slide` and `approach`, for a cell whose contacts are
    /// converged), then force-guided insertion with tilt compensation; writes
    /// DIR/baseline-<program>[-grip]-<case>.json and .md. Without `--search`, the most
    /// successful on the cell: on the default cell `approach` about the grip on a flat plate
    /// and `across-slide` about the tip on a tilted one; with `pgs_iterations = 1` in
    /// `--config`, `moment` about the tip (docs/RESULTS.md, 2026-12-21 and 2026-12-22).
    Baseline(Box<eval::BaselineArgs>),
    /// Run trained skills as a cell would, with no learner: per trial the greedy search from
    /// the case's start, then the greedy insertion from wherever it left the peg, on the
    /// simulated cell (`--robot sim`: the same trials as `tenon eval --seed` gives) or on a
    /// controller behind tenon's UDP protocol (`--robot udp://HOST:PORT`, e.g. `tenon
    /// sim-robot --bind`); prints a line per trial and the summary, writes
    /// DIR/deploy-<case>.json and DIR/deploy-<case>-trials.jsonl. `tenon-edge run` is the same
    /// on a small computer, without the training stack.
    Deploy {
        /// The robot: `sim`, the simulated cell in this process (the cell `tenon train`
        /// learns on), or `udp://HOST:PORT`, a controller speaking tenon's robot protocol.
        #[arg(long, default_value = "sim")]
        robot: String,
        #[command(flatten)]
        deploy: deploy::DeployArgs,
        /// sim-robot configuration in TOML, over the training cell (`--robot sim` only).
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Export a trained skill for other runtimes: `--onnx CKPT OUT.onnx` writes the
    /// Q-network as an ONNX model (opset 14: two LSTM operators and a Gemm head) that a host
    /// steps once per 40 ms, the LSTM states explicit inputs (`h1`, `c1`, `h2`, `c2`, zeros at
    /// an episode's start) and outputs (`h1_out`, …) beside `observation` [1, 1, 7] and
    /// `q` [1, actions]. The skill (search or insertion) is told by the checkpoint's shape.
    Export {
        /// The checkpoint and the ONNX file to write.
        #[arg(long, num_args = 2, value_names = ["CKPT", "OUT"], required = true)]
        onnx: Vec<PathBuf>,
    },
    /// Run the learner service (Algorithm 2): take experience from actors over Zenoh, train,
    /// publish weights (and serve the newest to late joiners), control and metrics.
    Learner(Box<service::LearnerArgs>),
    /// Run one simulated robot as an actor (Algorithm 1): follow the learner's weights and
    /// control, publish experience and episode metrics, until the learner says stop or Ctrl-C
    /// (the current episode is finished and published first).
    Actor {
        /// The learner's endpoint, e.g. tcp/127.0.0.1:7447.
        #[arg(long)]
        connect: String,
        /// The robot: `sim`, the simulated cell in this process; or `udp://HOST:PORT`, a
        /// controller speaking tenon's robot protocol (docs/robot-udp.md), such as `tenon
        /// sim-robot --bind HOST:PORT`, driven through the bridge: step by step in lockstep,
        /// or holding the 40 ms step on a real-time controller's clock.
        #[arg(long, default_value = "sim")]
        robot: String,
        /// Run name: all keys live under tenon/<run>/.
        #[arg(long, default_value = "default")]
        run: String,
        /// This actor's id (its experience key and liveliness token); by default sim-<pid>.
        #[arg(long)]
        id: Option<String>,
        /// Seed of the scenario and exploration draws.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Stop after this many episodes.
        #[arg(long)]
        episodes: Option<u64>,
        /// A trained search skill (.safetensors): insertion episodes then start where it,
        /// run greedily, leaves the peg, as in the paper.
        #[arg(long)]
        search_weights: Option<PathBuf>,
        /// How that search acts on its network (`plain`: as `tenon train`'s insertion stage
        /// runs it).
        #[arg(long, value_enum, default_value_t = eval::GreedyKind::Plain)]
        search_policy: eval::GreedyKind,
        /// Search with the paper's vertical peg, without the orientation calibration on the
        /// plate before each search (as `tenon train --no-calibration`).
        #[arg(long)]
        no_calibration: bool,
        /// The search from 3 mm on the 3 mm case only, the paper's stage (as `tenon train
        /// --no-rehearsal`).
        #[arg(long)]
        no_rehearsal: bool,
        /// sim-robot configuration in TOML, over the training cell.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Rotation step Rd of the insertion's rotating actions, degrees (as `tenon train
        /// --rotation-step-deg`; the learner's skill must have been trained with it)
        /// [default: 0.02; 0.1 with --no-calibration].
        #[arg(long)]
        rotation_step_deg: Option<f64>,
        /// The insertion's cost of a turning step (as `tenon train --rotation-cost`; 0: the
        /// paper's rewards).
        #[arg(long, default_value_t = skills::DEFAULT_ROTATION_COST)]
        rotation_cost: f64,
        /// The search's success drop Δzs, mm (as `tenon train --search-drop-mm`).
        #[arg(long, default_value_t = 0.5)]
        search_drop_mm: f64,
        /// Where completed episodes wait (one checksummed file each) until the learner's
        /// checkpoint holds them [default: runs/<run>/spool/<id>]. An actor restarted with the
        /// same --id and spool sends what the last one left, so a crash loses no episode.
        #[arg(long, conflicts_with = "no_spool")]
        spool: Option<PathBuf>,
        /// Keep waiting episodes in memory only (they survive a learner restart or a cut
        /// link, not this actor's crash).
        #[arg(long)]
        no_spool: bool,
        /// Episodes that may wait for the learner; at the bound the actor pauses until
        /// the learner acknowledges some (it never drops one).
        #[arg(long, default_value_t = 1000)]
        spool_max_episodes: usize,
        /// Seconds before an episode the learner has not acknowledged is sent again.
        #[arg(long, default_value_t = 5.0)]
        resend_after_s: f64,
        /// A Zenoh configuration file (JSON5, as Zenoh documents it: TLS, access control,
        /// routers); --connect is added to its endpoints.
        #[arg(long)]
        zenoh_config: Option<PathBuf>,
    },
    /// Serve the simulated cell as a robot controller over UDP (docs/robot-udp.md). In
    /// lockstep (the default) its cycles run when a host polls for them, as fast as it polls,
    /// and a run is reproducible sample for sample; with `--pace realtime` they run every 2 ms
    /// on the wall clock, as a controller's do. Prints the address it listens on, then serves
    /// until Ctrl-C. Faults can be injected to test a host, e.g.
    /// `tenon sim-robot --pace realtime --loss 0.2 --jitter-ms 10 --reorder 0.1`.
    SimRobot {
        /// Address to listen on, e.g. 127.0.0.1:7600 (port 0: any free port).
        #[arg(long, default_value = "127.0.0.1:7600")]
        bind: String,
        /// `lockstep` (cycles run when polled) or `realtime` (a cycle every 2 ms).
        #[arg(long, default_value = "lockstep", value_parser = ["lockstep", "realtime"])]
        pace: String,
        /// Probability that a datagram is dropped, each way (0 to 1).
        #[arg(long, default_value_t = 0.0)]
        loss: f64,
        /// Probability that a datagram arrives twice, each way.
        #[arg(long, default_value_t = 0.0)]
        duplicate: f64,
        /// Probability that one byte of a reply is changed.
        #[arg(long, default_value_t = 0.0)]
        corrupt: f64,
        /// Delay added to every datagram, each way, ms.
        #[arg(long, default_value_t = 0.0)]
        delay_ms: f64,
        /// A further delay per datagram drawn from 0 to this, ms (datagrams may pass each
        /// other).
        #[arg(long, default_value_t = 0.0)]
        jitter_ms: f64,
        /// Probability that a datagram is held back until the next one has passed it.
        #[arg(long, default_value_t = 0.0)]
        reorder: f64,
        /// Seed of the injected faults.
        #[arg(long, default_value_t = 1)]
        fault_seed: u64,
        /// sim-robot configuration in TOML, over the training cell.
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Watch a run: learner and episode metrics as they arrive, one line each.
    Monitor {
        /// An endpoint of the run, e.g. the learner's tcp/127.0.0.1:7447.
        #[arg(long)]
        connect: String,
        /// Run name.
        #[arg(long, default_value = "default")]
        run: String,
        /// Stop after this many seconds (default: until Ctrl-C).
        #[arg(long)]
        seconds: Option<f64>,
        /// A Zenoh configuration file (JSON5, as Zenoh documents it); --connect is added to
        /// its endpoints.
        #[arg(long)]
        zenoh_config: Option<PathBuf>,
    },
    /// Run a Zenoh router (Zenoh's own router, in this binary): learners, actors and monitors
    /// on other hosts or networks connect to it instead of to each other, e.g.
    /// `tenon router --listen tcp/0.0.0.0:7447`, then `tenon learner --connect
    /// tcp/ROUTER:7447 ...` and `tenon actor --connect tcp/ROUTER:7447 ...`. Runs until
    /// Ctrl-C.
    Router {
        /// Endpoints to listen on (repeatable), e.g. tcp/0.0.0.0:7447.
        #[arg(long, required = true)]
        listen: Vec<String>,
        /// A Zenoh configuration file (JSON5: TLS, access control); --listen is added to its
        /// endpoints.
        #[arg(long)]
        zenoh_config: Option<PathBuf>,
    },
    /// Write the secured deployment's Zenoh configuration files (docs/SECURITY.md): mutual
    /// TLS on every link, and the learner's access control (each actor publishes only its own
    /// experience; only the learner publishes weights and control). Reads CERTS/ca.pem and
    /// CERTS/<name>.pem and .key for the learner and every actor and monitor; writes
    /// OUT/learner.json5 and OUT/<name>.json5, for `--zenoh-config`.
    SecureProfile(Box<service::SecureProfileArgs>),
    /// Measure a component's speed; prints one JSON line.
    Bench {
        #[command(subcommand)]
        what: Bench,
    },
}

/// What `tenon train` was asked.
#[derive(clap::Args)]
struct TrainArgs {
    /// Simulated robots, each an actor node over loopback Zenoh (1: the paper's setting;
    /// learner and actor then alternate, and the run is reproducible from its seed).
    #[arg(long, default_value_t = 1)]
    actors: usize,
    /// Output folder.
    #[arg(long, default_value = "runs/train")]
    out: PathBuf,
    /// Seed of every draw (scenarios, exploration, initial weights).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Training episodes per stage (the paper's M).
    #[arg(long, default_value_t = 230)]
    episodes: usize,
    /// Training episodes between greedy evaluations.
    #[arg(long, default_value_t = 10)]
    eval_every: usize,
    /// Greedy episodes per evaluation: the periodic ones, which choose the weights a stage
    /// keeps, and each stage's final one on other scenarios. At 100 (about 33 per case) the
    /// kept searches' means differ from held-out ones by up to 0.2 s; 300 with --keep-within
    /// 1 keeps quicker insertions but takes the default run past 15 minutes
    /// (docs/RESULTS.md, "the quickest within 1 % of the most successes").
    #[arg(long, default_value_t = 100)]
    eval_episodes: usize,
    /// Trials per case of report.md, the end-to-end measurement after the last stage.
    #[arg(long, default_value_t = 100)]
    report_trials: usize,
    /// Run every periodic evaluation to its end. By default one stops as soon as 95 % is
    /// out of reach (episodes_to_95 only asks whether it was reached), and with --keep best
    /// as soon as it can no longer come within --keep-within of the successes of the best
    /// evaluation before it (its weights could not be kept); either way the stage keeps the
    /// same weights. The final evaluation of a stage always runs whole.
    #[arg(long)]
    full_evaluations: bool,
    /// Train one skill per Table II configuration, as the paper did: per case (paper-1:
    /// 10 µm at 0° from 1 mm; paper-A: from 3 mm, after 1 mm; paper-B: 20 µm at 1.6°) its
    /// own searches and insertion, seven stages named <case>_<stage>. By default one
    /// search and one insertion skill serve all three, each episode drawing its case.
    #[arg(long)]
    per_configuration: bool,
    /// Which weights a stage ends with (saves, hands on to the next stages and reports):
    /// best, those of its best evaluation run whole (≥ 95 %, or any with
    /// --full-evaluations: the quickest of those within --keep-within of the most successes,
    /// then the later), or the last where none qualifies; judged afterwards on scenarios no
    /// periodic evaluation ran. last: the paper's.
    #[arg(long, value_enum, default_value_t = train::Keep::Best)]
    keep: train::Keep,
    /// With --keep best, the evaluations it chooses from: those within this percentage of
    /// the evaluation's episodes (rounded down: 1 % of 300 is 3) of the most successes, of
    /// which it keeps the quickest (mean time of the successful episodes). A few successes
    /// in 300 are sampling noise, and the first evaluation to reach the most otherwise
    /// locks out every quicker one after it; 0: the most successes, then the quickest.
    #[arg(long, default_value_t = 0.0)]
    keep_within: f64,
    /// Only these stages (comma-separated: search-1mm, search-3mm, insertion; with
    /// --per-configuration also a case's own, e.g. paper-B_insertion).
    #[arg(long, value_delimiter = ',')]
    stages: Vec<String>,
    /// Rotation step Rd of the insertion's rotating actions, degrees, which the paper leaves
    /// open [default: 0.02; 0.1 with --no-calibration]. A calibrated peg inserts by pushing,
    /// and a 0.1° turn wedges the 10 µm peg after about 6 mm of depth; an uncalibrated peg
    /// must be turned 1.6° to the tilted plate, which 0.02° steps cannot do within kmax
    /// (docs/RESULTS.md, "a smaller rotation step").
    #[arg(long)]
    rotation_step_deg: Option<f64>,
    /// The insertion's reward for a step that turns the peg and does not end the episode is
    /// minus this: an effort cost beyond the paper, whose only reward is eq. 5 or 7 at the end
    /// (one step's share of eq. 5 is 1/kmax = 0.0033). Without it the learned insertion turns
    /// the calibrated peg where pushing alone is quickest (docs/RESULTS.md, "an effort cost
    /// for turning"). 0: the paper's rewards.
    #[arg(long, default_value_t = skills::DEFAULT_ROTATION_COST)]
    rotation_cost: f64,
    /// The search's success drop Δzs, mm: the search succeeds once Pz has fallen this far
    /// (the paper's 0.5 mm). On the 1.6° plate a vertical peg straddling the mouth falls
    /// R·tan θ = 0.49 mm without entering (docs/RESULTS.md, "the 1.6° hand-over").
    #[arg(long, default_value_t = 0.5)]
    search_drop_mm: f64,
    /// Search with the paper's vertical peg: no orientation calibration on the plate before
    /// each search. By default the robot first nulls the moment under Fz = 20 N on the
    /// plate's face away from the hole (the paper's own calibration, Sec. IV-B, done on the
    /// plate it faces), so that on the 1.6° plate the face meets the mouth flush instead of
    /// straddling it (docs/RESULTS.md, "the orientation calibration").
    #[arg(long)]
    no_calibration: bool,
    /// Train the search from 3 mm on the 3 mm case only, as the paper's stage did. By
    /// default that stage (whose weights are the search of every case: the insertion
    /// stage's search in place, report.md, `tenon eval`) also draws the 1 mm cases, each
    /// from 1 mm, a third of its episodes each, and is judged on all three: trained on the
    /// flat 3 mm case alone it forgot part of the 1.6° search (seed 2's paper-B end to end:
    /// 98 % with the 1 mm stage's search, 92 % with the 3 mm stage's; docs/RESULTS.md,
    /// "rehearsal").
    #[arg(long)]
    no_rehearsal: bool,
    /// How the trained skills act in report.md, as deployed (`tenon eval --policy`):
    /// `symmetric` (beyond the paper) takes the action of the largest Q averaged over the
    /// cell's eight symmetric frames, the frames training augments with, so no start
    /// direction is learned worse than its mirror images; `plain` is the paper's argmax of Q.
    /// Training itself (its evaluations, which choose the kept weights, and the search an
    /// insertion stage starts from) acts on the network's own argmax either way
    /// (docs/RESULTS.md, "the symmetric policy").
    #[arg(long, value_enum, default_value_t = eval::GreedyKind::Symmetric)]
    policy: eval::GreedyKind,
    /// Whether the trained search breaks its closed loops in report.md, as deployed (`tenon
    /// eval --loops`): `break` (beyond the paper) takes the action of the next-highest Q
    /// where the greedy one would complete the second run of a cycle of 2 to 8 actions whose
    /// forces add up to zero, a loop that goes nowhere; `keep` is the paper's greedy action
    /// at every step. Training acts on the network's own argmax either way
    /// (docs/RESULTS.md, "closed loops broken").
    #[arg(long, value_enum, default_value_t = eval::LoopRule::Break)]
    loops: eval::LoopRule,
    /// Domain randomisation (beyond the paper): each training episode's cell draws its
    /// friction coefficient uniformly from the cell's ± this, so the skills learn across
    /// cells that differ from the nominal one; the evaluations and report.md stay on the
    /// nominal cell. 0: every episode at the cell's friction, as the paper's one robot.
    #[arg(long, default_value_t = 0.0)]
    friction_spread: f64,
    /// Run each stage's learner and actors as `tenon learner` and `tenon actor` child
    /// processes, Zenoh clients of a router in this one: the deployment's shape on one
    /// machine. They are supervised: one that dies is restarted, the learner from its
    /// checkpoint (--resume, every 5 s), an actor with its id and spool, so no completed
    /// episode is lost. Their logs, checkpoint and spools are in DIR/processes/<stage>/
    /// (cleared when the stage starts), and summary.json counts each stage's episodes
    /// completed against those the learner took.
    /// Not reproducible from the seed, even with one actor (evaluations take the newest
    /// published weights).
    #[arg(long)]
    processes: bool,
    /// Fault injection, with --processes: SIGKILL a random actor every this many seconds,
    /// and the learner once, halfway through the last stage; each is restarted as after a
    /// crash. summary.json counts the kills (e.g. `--actors 4 --processes --chaos-every-s 20`).
    #[arg(long, requires = "processes")]
    chaos_every_s: Option<f64>,
    /// Learner preset in TOML: any of the learner's knobs (the flags under "Learner" name
    /// them, with '_' for '-'), over the embedded defaults (presets/train.toml, themselves
    /// over the paper's); the flags override it.
    #[arg(long)]
    learner_config: Option<PathBuf>,
    /// sim-robot configuration in TOML: any subset of `SimConfig`'s fields, over the
    /// training cell (`SimConfig::training`: the default cell with a 1.25e-4 (m/s)/N lateral force
    /// gain, the insertion's compliance mode and a 7.5e-4 (m/s)/N z gain).
    #[arg(long)]
    config: Option<PathBuf>,
    #[command(flatten, next_help_heading = "Learner (over presets/train.toml)")]
    knobs: learner::config::LearnerFile,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum SkillArg {
    Search,
    Insertion,
}

impl From<SkillArg> for protocol::Skill {
    fn from(s: SkillArg) -> Self {
        match s {
            SkillArg::Search => protocol::Skill::Search,
            SkillArg::Insertion => protocol::Skill::Insertion,
        }
    }
}

#[derive(Subcommand)]
enum Bench {
    /// The UDP bridge against the controller emulator in real time on loopback: the 40 ms
    /// step as the host holds it (`cycle_ms_p50`, `cycle_ms_p99`, `late_cycles`: steps over
    /// 42 ms), failed cycles, and the cycles commands wait for. 1,000 steps take 40 s.
    Udp {
        /// Print the report as one JSON line (the default).
        #[arg(long)]
        json: bool,
        /// Steps (40 ms each) to time.
        #[arg(long, default_value_t = 1000)]
        cycles: usize,
        /// Probability that a datagram is dropped, each way.
        #[arg(long, default_value_t = 0.0)]
        loss: f64,
        /// A delay per datagram drawn from 0 to this, each way, ms.
        #[arg(long, default_value_t = 0.0)]
        jitter_ms: f64,
    },
    /// The simulated cell at full fidelity on one core: a seeded mix of search and insertion
    /// episodes (Table II's three cases) driven by random actions, on the default cell and on
    /// the training cell (`tenon train`'s, `SimConfig::training`), one JSON line each.
    /// `physics_hz` counts the physics steps actually taken (split at the mouth) per simulated
    /// second; `configured_physics_hz` is the unsplit rate. `trace_hash` fingerprints every
    /// sensor sample, bit for bit: two builds that print the same hash for the same episodes
    /// and seed simulated the same trajectories, so only their speed differs.
    Sim {
        /// Print the report as one JSON line (the default; kept for symmetry with other benches).
        #[arg(long)]
        json: bool,
        /// Episodes to run, half search and half insertion.
        #[arg(long, default_value_t = 24)]
        episodes: usize,
        /// Seed of the scenario and action draws.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// sim-robot configuration in TOML (any subset of the fields of `SimConfig`), over each
        /// cell benchmarked.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Which cell to run: `default`, `training` or `both`.
        #[arg(long, value_enum, default_value_t = BenchCell::Both)]
        cell: BenchCell,
        /// Run each cell this many times, the cells taking turns, and report the median round
        /// (`realtime_factor`, of an even count the lower middle one) with every round's speed
        /// (`realtime_factors`, `realtime_factor_min`, `realtime_factor_max`). Rounds must
        /// simulate the same trajectories (the same `trace_hash`), or the bench fails. On a
        /// machine whose speed drifts, 5 rounds say more than one.
        #[arg(long, default_value_t = 1)]
        rounds: usize,
    },
    /// Full learner updates (online and target forward, double-DQN target, Huber loss,
    /// backward through time, clipping, Adam) on random experience: by default as `tenon
    /// train` trains insertion, batch 64 of whole 300-step episodes, the paper's LSTM 20 and 15,
    /// 5 actions. Reports updates/s and trained steps/s.
    ///
    /// Examples: `tenon bench learner --sequence-length 40` (64 × 40 stored-state sequences);
    /// `--backend candle --threads 1`; `--hidden 128,64`.
    Learner {
        /// Print the report as one JSON line (the default).
        #[arg(long)]
        json: bool,
        /// Updates to time (after one untimed).
        #[arg(long, default_value_t = 50)]
        updates: usize,
        /// Sequences per minibatch (the paper's P_batch = 64).
        #[arg(long, default_value_t = 64)]
        batch: usize,
        /// Trained steps per sequence; 0: whole episodes, as `tenon train` samples them.
        #[arg(long, visible_alias = "length", default_value_t = 0)]
        sequence_length: usize,
        /// Steps of each episode in the benchmark's pool (insertion's k_max = 300).
        #[arg(long, default_value_t = 300)]
        episode_steps: usize,
        /// The update's code: fused (the CPU kernels) or candle (candle-nn's LSTM, autograd).
        #[arg(long, value_enum, default_value_t = learner::update::Backend::Fused)]
        backend: learner::update::Backend,
        /// Where the candle backend computes.
        #[arg(long, value_enum, default_value_t = learner::stock::ComputeDevice::Cpu)]
        device: learner::stock::ComputeDevice,
        /// Threads per update; 0: every core.
        #[arg(long, default_value_t = 0)]
        threads: usize,
        /// The LSTM layers' sizes, H1,H2 (the paper's: 20,15).
        #[arg(long, value_parser = parse_hidden, default_value = "20,15")]
        hidden: (u16, u16),
    },
    /// Zenoh transport on loopback TCP: experience ingest from N actor sessions into the
    /// learner's replay pool (steps/s), and the latency from publishing weights to all N
    /// actors holding them decoded, checksummed and loaded.
    Transport {
        /// Print the report as one JSON line (the default).
        #[arg(long)]
        json: bool,
        /// Actor sessions.
        #[arg(long, default_value_t = 8)]
        actors: usize,
        /// 100-step episodes each actor sends (3 chunks each).
        #[arg(long, default_value_t = 200)]
        episodes: usize,
        /// Weight publications timed.
        #[arg(long, default_value_t = 200)]
        rounds: usize,
    },
    /// The acting network's hand-written forward pass: one greedy step at batch 1 with the LSTM
    /// state carried (the paper's network: 7 inputs, LSTM 20 and 15, 5 actions).
    Policy {
        /// Print the report as one JSON line (the default).
        #[arg(long)]
        json: bool,
        /// Greedy steps to time.
        #[arg(long, default_value_t = 200_000)]
        steps: u64,
    },
}

/// `tenon train`'s learner defaults (over the paper's): `presets/train.toml`.
const TRAIN_PRESET: &str = include_str!("../../presets/train.toml");

fn train_preset() -> Result<learner::config::LearnerFile> {
    toml::from_str(TRAIN_PRESET).context("in the embedded learner preset presets/train.toml")
}

/// The learner flags' help with their defaults, read from the configuration they set (one
/// place for each default): the paper's, and for `train` also `presets/train.toml`'s.
fn with_knob_defaults(mut cli: clap::Command) -> clap::Command {
    use learner::config::LearnerFile;
    let paper = LearnerFile::of(&learner::service::ServiceConfig::paper(
        "help",
        protocol::Skill::Search,
        "search-1mm",
    ));
    let train = train_preset().unwrap_or_default();
    let train_values: std::collections::BTreeMap<_, _> = train.values().into_iter().collect();
    // Only the knobs that are flags (`lockstep` and `seed` are preset only, and `--seed` is
    // the commands' own).
    let flags = <LearnerFile as clap::Args>::augment_args(clap::Command::new("knobs"));
    let is_flag = |key: &str| flags.get_arguments().any(|a| a.get_id() == key);
    for (cmd, with_train) in [("train", true), ("learner", false)] {
        let notes: std::collections::BTreeMap<&str, String> = paper
            .values()
            .into_iter()
            .filter(|(key, _)| is_flag(key))
            .filter_map(|(key, value)| {
                let value = value?;
                let over = train_values
                    .get(key)
                    .cloned()
                    .flatten()
                    .filter(|_| with_train);
                Some((
                    key,
                    match over {
                        Some(t) => format!("[default: {t}; the paper's: {value}]"),
                        None => format!("[default: {value}]"),
                    },
                ))
            })
            .collect();
        cli = cli.mut_subcommand(cmd, |c| {
            c.mut_args(|a| match notes.get(a.get_id().as_str()) {
                Some(note) => {
                    let help = a.get_help().map(|h| h.to_string()).unwrap_or_default();
                    a.help(format!("{help} {note}"))
                }
                None => a,
            })
        });
    }
    cli
}

/// A learner preset from TOML (an empty one without a file).
pub fn load_learner_preset(path: Option<&PathBuf>) -> Result<learner::config::LearnerFile> {
    let Some(p) = path else {
        return Ok(Default::default());
    };
    let text = std::fs::read_to_string(p)
        .with_context(|| format!("reading learner preset {}", p.display()))?;
    toml::from_str(&text).with_context(|| format!("in learner preset {}", p.display()))
}

/// A sim-robot configuration: `base` with the fields a TOML file sets replaced.
fn load_sim_config_over(base: SimConfig, path: Option<&PathBuf>) -> Result<SimConfig> {
    let config = match path {
        None => base,
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("reading sim-robot configuration {}", p.display()))?;
            let overrides: toml::Table = toml::from_str(&text)
                .with_context(|| format!("parsing sim-robot configuration {}", p.display()))?;
            let mut merged = toml::Table::try_from(&base)?;
            for (k, v) in overrides {
                merged.insert(k, v);
            }
            merged
                .try_into()
                .with_context(|| format!("in sim-robot configuration {}", p.display()))?
        }
    };
    config.validate()?;
    Ok(config)
}

fn load_sim_config(path: Option<&PathBuf>) -> Result<SimConfig> {
    load_sim_config_over(SimConfig::default(), path)
}

/// The cells `tenon bench sim` runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum BenchCell {
    Default,
    Training,
    Both,
}

/// Refuses skill settings no skill can use, naming the flag.
fn check_skill_flags(
    rotation_step_deg: f64,
    search_drop_mm: f64,
    rotation_cost: f64,
) -> Result<()> {
    for (flag, v) in [
        ("--rotation-step-deg", rotation_step_deg),
        ("--search-drop-mm", search_drop_mm),
    ] {
        if !(v.is_finite() && v > 0.0 && v < 10.0) {
            bail!("{flag} {v}: must be a positive number below 10");
        }
    }
    if !(rotation_cost.is_finite() && (0.0..=skills::MAX_ROTATION_COST).contains(&rotation_cost)) {
        bail!(
            "--rotation-cost {rotation_cost}: must lie in [0, {}] (one step's share of eq. 5 is 1/300)",
            skills::MAX_ROTATION_COST
        );
    }
    Ok(())
}

/// `tenon train`: the embedded learner defaults, a preset file over them, the flags over
/// both; the training cell with a sim-robot file over it.
fn train_command(args: TrainArgs) -> Result<()> {
    let TrainArgs {
        actors,
        out,
        seed,
        episodes,
        eval_every,
        eval_episodes,
        report_trials,
        full_evaluations,
        per_configuration,
        keep,
        keep_within,
        stages,
        rotation_step_deg,
        rotation_cost,
        search_drop_mm,
        no_calibration,
        no_rehearsal,
        policy,
        loops,
        friction_spread,
        processes,
        chaos_every_s,
        learner_config,
        knobs,
        config,
    } = args;
    let chaos_every = match chaos_every_s {
        Some(s) if (0.5..=86_400.0).contains(&s) => Some(std::time::Duration::from_secs_f64(s)),
        Some(s) => bail!("--chaos-every-s {s}: from 0.5 to 86400 seconds"),
        None => None,
    };
    // The embedded defaults, a preset file over them, the flags over both.
    let mut learner = train_preset()?;
    learner.override_with(&load_learner_preset(learner_config.as_ref())?);
    learner.override_with(&knobs);
    let sim = load_sim_config_over(SimConfig::training(), config.as_ref())?;
    let rotation_step_deg =
        skills::rotation_step_deg_or_default(rotation_step_deg, !no_calibration);
    check_skill_flags(rotation_step_deg, search_drop_mm, rotation_cost)?;
    let opts = train::TrainOptions {
        out,
        actors,
        seed,
        episodes,
        eval_every,
        eval_episodes,
        sim,
        learner,
        stages,
        rotation_step_deg,
        rotation_cost,
        search_drop_mm,
        calibrate_orientation: !no_calibration,
        rehearse: !no_rehearsal,
        full_evaluations,
        per_configuration,
        keep,
        keep_within_pct: keep_within,
        report_trials,
        policy,
        loops,
        friction_spread,
        processes,
        chaos_every,
    };
    let summary = train::run(&opts)?;
    println!(
        "summary: {}, results: {}",
        summary.display(),
        summary.with_file_name("results.md").display()
    );
    Ok(())
}

/// `--hidden H1,H2`: two LSTM sizes from 1 to 1024.
fn parse_hidden(s: &str) -> Result<(u16, u16), String> {
    let bad = || format!("{s:?}: expected two sizes from 1 to 1024, as H1,H2 (e.g. 20,15)");
    let (a, b) = s.split_once(',').ok_or_else(bad)?;
    let size = |v: &str| {
        v.trim()
            .parse::<u16>()
            .ok()
            .filter(|n| (1..=1024).contains(n))
            .ok_or_else(bad)
    };
    Ok((size(a)?, size(b)?))
}

/// `tenon bench …`: one JSON line.
fn bench(what: Bench) -> Result<()> {
    match what {
        Bench::Sim {
            json: _,
            episodes,
            seed,
            config,
            cell,
            rounds,
        } => {
            if episodes == 0 {
                bail!("--episodes must be at least 1");
            }
            if rounds == 0 || rounds > 100 {
                bail!("--rounds must be 1 to 100");
            }
            let mut cells = Vec::new();
            if cell != BenchCell::Training {
                cells.push(("default", load_sim_config(config.as_ref())?));
            }
            if cell != BenchCell::Default {
                cells.push((
                    "training",
                    load_sim_config_over(SimConfig::training(), config.as_ref())?,
                ));
            }
            let mut runs: Vec<Vec<_>> = cells.iter().map(|_| Vec::new()).collect();
            for round in 1..=rounds {
                for ((name, c), runs) in cells.iter().zip(&mut runs) {
                    if rounds > 1 {
                        eprintln!("round {round}/{rounds}: the {name} cell");
                    }
                    runs.push(sim_robot::bench::run(name, c.clone(), episodes, seed)?);
                }
            }
            for runs in runs {
                let report = sim_robot::bench::summarize(runs)?;
                println!("{}", serde_json::to_string(&report)?);
            }
        }
        Bench::Learner {
            json: _,
            updates,
            batch,
            sequence_length,
            episode_steps,
            backend,
            device,
            threads,
            hidden: (h1, h2),
        } => {
            if updates == 0 || updates > 1_000_000 || batch == 0 || batch > 4096 {
                bail!("--updates must be 1 to 1,000,000 and --batch 1 to 4096");
            }
            if episode_steps == 0 || episode_steps > 10_000 || sequence_length > episode_steps {
                bail!(
                    "--episode-steps must be 1 to 10,000 and --sequence-length at most --episode-steps ({episode_steps})"
                );
            }
            let config = learner::update::UpdateConfig {
                backend,
                device,
                threads,
                ..Default::default()
            };
            config.validate().map_err(|e| anyhow!("--{e}"))?;
            let report = learner::bench::run(&learner::bench::LearnerBench {
                backend,
                device,
                threads,
                batch,
                sequence_length,
                episode_steps,
                h1,
                h2,
                updates,
            })
            .map_err(|e| anyhow!("learner benchmark: {e}"))?;
            println!("{}", serde_json::to_string(&report)?);
        }
        Bench::Transport {
            json: _,
            actors,
            episodes,
            rounds,
        } => {
            let r = bench_transport::run(actors, episodes, rounds)?;
            println!("{}", serde_json::to_string(&r)?);
        }
        Bench::Udp {
            json: _,
            cycles,
            loss,
            jitter_ms,
        } => {
            if cycles == 0 || cycles > 1_000_000 {
                bail!("--cycles {cycles}: from 1 to 1,000,000");
            }
            let faults = robot_udp::emulator::Faults {
                loss,
                jitter_ms,
                ..Default::default()
            };
            let r = bench_udp::run(cycles, faults, SimConfig::training())?;
            println!("{}", serde_json::to_string(&r)?);
        }
        Bench::Policy { json: _, steps } => {
            if steps == 0 {
                bail!("--steps must be at least 1");
            }
            println!("{}", deploy::bench::policy(steps, None)?);
        }
    }
    Ok(())
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            // The cause chain on one line, no backtrace: this is for a person.
            eprintln!("error: {e:#}");
            std::process::ExitCode::from(2)
        }
    }
}

fn run() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| {
                tracing_subscriber::EnvFilter::new(
                    "info,zenoh=warn,zenoh_transport=warn,zenoh_link_tcp=warn",
                )
            }),
        )
        .with_writer(std::io::stderr)
        // Colour for a person at a terminal, none in a file or a pipe.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let cli = {
        use clap::{CommandFactory, FromArgMatches};
        let matches = with_knob_defaults(Cli::command()).get_matches();
        Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit())
    };
    match cli.command {
        Command::Train(args) => train_command(*args)?,
        Command::Eval(args) => {
            let sim = load_sim_config_over(SimConfig::training(), args.run.config.as_ref())?;
            eval::eval(&args, sim)?
        }
        Command::Baseline(args) => {
            let sim = load_sim_config_over(SimConfig::training(), args.run.config.as_ref())?;
            eval::baseline(&args, sim)?
        }
        Command::Deploy {
            robot,
            deploy,
            config,
        } => {
            let robot = service::RobotChoice::parse(&robot)?;
            let sim = load_sim_config_over(SimConfig::training(), config.as_ref())?;
            service::deploy(&deploy, robot, sim)?
        }
        Command::Export { onnx } => {
            let [ckpt, out] = &onnx[..] else {
                bail!("--onnx takes the checkpoint and the ONNX file to write");
            };
            let (skill, net) = deploy::load_any_skill(ckpt)?;
            let bytes = deploy::onnx::export(&net);
            std::fs::write(out, &bytes).with_context(|| format!("writing {}", out.display()))?;
            let s = net.shape();
            println!(
                "wrote {} ({} bytes): the {skill} skill, LSTM {} and {}, {} actions, ONNX opset {}",
                out.display(),
                bytes.len(),
                s.h1,
                s.h2,
                s.actions,
                deploy::onnx::OPSET
            );
        }
        Command::Learner(args) => service::learner(*args)?,
        Command::Actor {
            connect,
            robot,
            run,
            id,
            seed,
            episodes,
            search_weights,
            search_policy,
            no_calibration,
            no_rehearsal,
            config,
            rotation_step_deg,
            rotation_cost,
            search_drop_mm,
            spool,
            no_spool,
            spool_max_episodes,
            resend_after_s,
            zenoh_config,
        } => {
            let robot = service::RobotChoice::parse(&robot)?;
            let sim = load_sim_config_over(SimConfig::training(), config.as_ref())?;
            let id = id.unwrap_or_else(|| format!("sim-{}", std::process::id()));
            if spool_max_episodes == 0 {
                bail!("--spool-max-episodes 0: at least one episode must be able to wait");
            }
            if !(resend_after_s.is_finite() && resend_after_s > 0.0) {
                bail!("--resend-after-s {resend_after_s}: must be a positive number of seconds");
            }
            let rotation_step_deg =
                skills::rotation_step_deg_or_default(rotation_step_deg, !no_calibration);
            check_skill_flags(rotation_step_deg, search_drop_mm, rotation_cost)?;
            let outbox = actor::outbox::OutboxConfig {
                spool: (!no_spool).then(|| {
                    spool.unwrap_or_else(|| PathBuf::from(format!("runs/{run}/spool/{id}")))
                }),
                max_episodes: spool_max_episodes,
                resend_after: std::time::Duration::from_secs_f64(resend_after_s),
            };
            service::actor(service::ActorArgs {
                robot,
                connect,
                zenoh_config,
                run,
                outbox,
                id,
                seed,
                episodes,
                search_weights,
                search_symmetric: search_policy.symmetric(),
                calibrate_orientation: !no_calibration,
                rehearse: !no_rehearsal,
                rotation_step_rad: rotation_step_deg.to_radians(),
                rotation_cost,
                search_drop_m: search_drop_mm * 1e-3,
                sim,
            })?
        }
        Command::SimRobot {
            bind,
            pace,
            loss,
            duplicate,
            corrupt,
            delay_ms,
            jitter_ms,
            reorder,
            fault_seed,
            config,
        } => {
            let sim = load_sim_config_over(SimConfig::training(), config.as_ref())?;
            let faults = robot_udp::emulator::Faults {
                loss,
                duplicate,
                corrupt,
                delay_ms,
                jitter_ms,
                reorder,
                seed: fault_seed,
            };
            faults.validate().map_err(|e| anyhow::anyhow!("--{e}"))?;
            let pace = match pace.as_str() {
                "realtime" => robot_udp::emulator::Pace::RealTime,
                _ => robot_udp::emulator::Pace::Lockstep,
            };
            service::sim_robot(&bind, sim, pace, faults)?
        }
        Command::Monitor {
            connect,
            run,
            seconds,
            zenoh_config,
        } => {
            let d = match seconds {
                Some(s) if s.is_finite() && s > 0.0 => Some(std::time::Duration::from_secs_f64(s)),
                Some(s) => bail!("--seconds {s}: must be a positive number"),
                None => None,
            };
            service::monitor(&connect, zenoh_config.as_deref(), &run, d)?
        }
        Command::Router {
            listen,
            zenoh_config,
        } => service::router(&listen, zenoh_config.as_deref())?,
        Command::SecureProfile(args) => service::secure_profile(&args)?,
        Command::Bench { what } => bench(what)?,
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `presets/paper-cell.toml` over the training cell gives back the paper's held lateral
    /// axes and the earlier z gain, and touches nothing else.
    #[test]
    fn the_paper_cell_preset_restores_the_held_axes_and_the_earlier_z_gain() {
        let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../presets/paper-cell.toml");
        let cell = load_sim_config_over(SimConfig::training(), Some(&path)).expect("the preset");
        assert_eq!(
            cell,
            SimConfig {
                insertion_compliance: false,
                admittance_m_s_n: 7.0e-4,
                ..SimConfig::training()
            }
        );
        assert_ne!(cell, SimConfig::training());
        assert_eq!(cell.lateral_admittance_m_s_n, 1.25e-4);
    }
}
