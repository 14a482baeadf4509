"""Typed configurations of the learning stack (kept apart from the models, as in lerobot).

Every checkpoint stores the configuration its model was built from, so a run
folder is self-describing: ``AutoEncoderConfig`` and ``PBLSTMConfig`` rebuild the
networks, ``TrainConfig`` records how they were trained, ``PolicyConfig`` says how
the parametric bias is chosen at run time.
"""

from __future__ import annotations

from dataclasses import dataclass, field

# Version of the run folder's checkpoints (autoencoder.pt, pblstm.pt); bumped on any
# change that an older LoadPolicy could misread.
CHECKPOINT_VERSION = 1
AUTOENCODER_FILE = "autoencoder.pt"
PBLSTM_FILE = "pblstm.pt"
SUMMARY_FILE = "train_summary.json"

# Batch keys of a training sequence batch (lerobot style: named constants).
STATE = "state"  # s: image latent + scaled wrenches
COMMAND = "command"  # u: whole-body joint command (the target u_t+1)
COMMAND_INPUT = "command_input"  # the input u_t where it differs (a corrective episode's executed command)
MASK = "mask"  # 1 where a time step is real data (sequences are padded to one length)
DEMO_INDEX = "demo_index"  # row of the parametric bias table
AT_STOP = "at_stop"  # True at the steps of a stop of the demonstrator (TrainConfig.command_hold_joints)
TARGET_WEIGHT = "target_weight"  # the loss weight of each step as a target (TrainConfig.onset_weight)


# TrainConfig.command_hold_joints: which joints' input commands the command hold holds.
COMMAND_HOLD_JOINTS = ("all", "hands", "hands_and_stops", "hands_and_grasp_stops")
# The choices that hold every joint at some of the demonstrator's stops (PBLSTMLoss's
# command_hold_at_stops): at all of them, or at those with the fingers closed only.
COMMAND_HOLD_AT_STOPS = ("hands_and_stops", "hands_and_grasp_stops")
# TrainConfig.onset_stops: at which of the demonstrator's stops the onset weight weighs the
# next motion's first steps: all of them, those with the fingers closed (the grasp's wait),
# or those whose next motion is the body's and not the fingers' (not the close).
ONSET_STOPS = ("all", "grasp", "body")
# TrainConfig.onset_joints: which targets of an onset step the onset weight weighs: all of
# (s, u), or the body joints' commands only (not the fingers' nor the state).
ONSET_JOINTS = ("all", "body")
# TrainConfig.layout_latent_target: what the layout supervision ties latent numbers to.
LAYOUT_LATENT_TARGETS = ("place", "place_and_grasp_offset")


@dataclass
class AutoEncoderConfig:
    """Args of AutoEncoder: 3 x 96 x 128 RGB -> latent_dim -> RGB."""

    image_height: int = 96
    image_width: int = 128
    # Dimension of the latent code (the paper compresses the image to 12 numbers).
    latent_dim: int = 12
    # Output channels of the encoder's stride-2 4x4 convolutions (the decoder mirrors them).
    channels: list[int] = field(default_factory=lambda: [16, 32, 64, 64])
    # Encoder head: "conv" (the convolutions above, a linear layer and tanh) or
    # "keypoints" (a deep spatial autoencoder: latent_dim / 2 feature maps at 1/4
    # resolution, each reduced by a spatial soft-argmax to the image coordinates (x, y)
    # of what it responds to; models.AutoEncoder).
    encoder: str = "conv"
    # Channels of the keypoint encoder's two stride-2 and one stride-1 convolutions.
    keypoint_channels: list[int] = field(default_factory=lambda: [16, 32, 32])


@dataclass
class PBLSTMConfig:
    """Args of PBLSTM (paper: 4 FC, 2 LSTM, 4 FC layers, tanh, 2-d parametric bias)."""

    # Dimension of s (image latent + wrenches) and u (joint command).
    state_dim: int = 12 + 24
    command_dim: int = 45
    # Dimension of the parametric bias p and number of rows (one per demonstration).
    pb_dim: int = 2
    num_demos: int = 1
    # Widths of the four input FC layers, the LSTM layers and the first three output FC layers.
    input_widths: list[int] = field(default_factory=lambda: [128, 128, 128, 128])
    lstm_hidden: int = 128
    output_widths: list[int] = field(default_factory=lambda: [128, 128, 128])
    # True: the command output is a step from the input, u_{t+1} = u_t + f(s_t, u_t, p)
    # (normalized units; the same ten layers, f is their output), so that a still command
    # costs the network nothing and its precision is not that of an absolute output
    # (docs/learning.md, "The command as a step"). False: u_{t+1} = f(s_t, u_t, p) (the
    # paper's form, the default).
    residual_command: bool = False


@dataclass
class TrainConfig:
    """Args of Train."""

    seed: int = 0
    # torch threads for the autoencoder (the project's machines have 2 cores) and for the
    # PB-LSTM, whose small matrix products gain nothing from a second thread. On a busy
    # machine a second OpenMP thread spins on barriers and runs several times slower than
    # one, unless the process starts with OMP_WAIT_POLICY=PASSIVE (docs/learning.md).
    num_threads: int = 2
    pblstm_threads: int = 1
    # Wall-clock budget (s) for the whole run; each phase stops early at its share.
    time_budget_s: float = 540.0
    # Share of the budget the autoencoder may use (the rest: encoding, PB-LSTM, figures).
    autoencoder_budget_share: float = 0.5
    # Seconds kept back at the end for encoding checks, figures and saving.
    reserve_s: float = 20.0

    # Autoencoder: epochs over all frames, Adam learning rate, minibatch size.
    autoencoder: AutoEncoderConfig = field(default_factory=AutoEncoderConfig)
    autoencoder_epochs: int = 10
    autoencoder_lr: float = 1e-3
    autoencoder_batch: int = 64
    # Train the autoencoder on at most this many frames per epoch (random subset; 10 Hz
    # frames are highly correlated). 0: all frames.
    autoencoder_frames_per_epoch: int = 4000

    # PB-LSTM: epochs over all demonstrations, Adam learning rates for weights and PBs.
    pblstm: PBLSTMConfig = field(default_factory=PBLSTMConfig)
    epochs: int = 400
    lr: float = 1e-3
    # The parametric biases get their own (larger) step: each row sees only its demo.
    pb_lr: float = 1e-2
    # Ensemble: how many PB-LSTMs learn the same sequences on the one autoencoder, member
    # k from seed + k. The policy averages their predicted next step (learning/policy.py).
    # One network's closed loop varies much with its training seed (docs/learning.md,
    # "An ensemble of PB-LSTMs"); their mean fell less often. Up to num_threads members
    # train at once, each in a process of its own; each gets the PB-LSTM's share of the
    # budget divided by the rounds that takes (4 members on 2 cores: 2 rounds).
    ensemble: int = 4
    # Keep the best select_members of the ensemble's networks (0: keep them all): the
    # subset whose mean, run free on the training demonstrations, aims best at the layout
    # (learning/member_selection.py). Scoring the subsets takes time after the training:
    # selection_reserve_s of the budget is kept back for it.
    select_members: int = 0
    selection_reserve_s: float = 90.0
    # Demonstrations per minibatch.
    batch: int = 16
    # Truncated BPTT window (steps); the LSTM state is carried (detached) across windows.
    seq_length: int = 50
    # Gaussian noise (normalized units) added to the network inputs during training, so
    # the closed loop at run time tolerates its own small errors (0: plain teacher forcing).
    input_noise: float = 0.02
    # Observation hold (0..1): the probability that a training window's observed state
    # inputs are held from a random step of it on (targets unchanged). The
    # network then cannot lean on the consequences of the demonstrator's own motion in the
    # observations (the wrench transients it causes) and must carry a motion from its own
    # commands and memory; in closed loop those consequences come only from its own,
    # smaller, motion, and without this the policy's first move died out (docs/learning.md).
    state_hold: float = 0.5
    # Command hold (0..1): the share of the state-held windows whose input commands u_t
    # are held from the same step too (the targets still move). At a stop of the
    # demonstrator (the pedal held down, the foot over its rest spot) the next motion's
    # onset shows in a teacher-forced window's inputs (the demonstrator's own u_t, and
    # the observations it causes) one step after it starts, so a network can learn to
    # copy the onset instead of timing it. In closed loop its inputs only move when it
    # moves, and it stays at the stop for ever (docs/learning.md, "The trash can's
    # stalls"). With both inputs held, the targets' onset must come from its memory.
    command_hold: float = 0.0
    # Which joints' input commands the command hold holds: "all", or "hands" (the finger
    # joints only; the body's still follow the recording). At the cloth's hover the onset
    # to copy is the fingers' close, and holding every joint (1.0) removed the stalls but
    # made the reach go to one place whatever the layout (docs/learning.md, "The cloth's
    # stalls at the tab"): with "hands" the network must time the close from memory and
    # may still read the reach's progress from its own body command. "hands_and_stops":
    # the fingers', and every joint's where the hold starts at a stop of the demonstrator
    # (learning/stall_probe.py FindStops: its command still for 0.3 s or more, then a
    # motion). There the body's inputs are still anyway and the hold hides only the next
    # motion's onset, so the body too must time it from memory (the cloth's pull after the
    # grasp stalled with "hands", docs/learning.md "The cloth's pull"), while during a
    # motion the body's inputs stay the recording. "hands_and_grasp_stops": as that, but
    # only at the stops where the fingers are closed (StopSteps' closed_only: a finger
    # command past the middle of its range in the episode), the grasp's wait before the
    # pull; the reach's waypoint stops keep the finger-only hold (there the all-joint hold
    # made the rest of the reach come from memory and miss, "The cloth's pull").
    command_hold_joints: str = "all"
    # Free-run windows (0..1): the share of minibatch windows in which, from a random step
    # of the window on (one for the minibatch), the input command u_t is the network's
    # own prediction of it (fed back as the policy runs; gradients flow through it within
    # the window) while the observations stay recorded. Teacher-forced, u_t already says
    # where the arm is, and reading the object's place from the image pays only for the
    # next step's small difference; fed back, a reach that ignores the layout misses by
    # the whole offset. Such windows skip the observation and command holds and cost
    # about 3 times as much. Tried on the cloth, whose networks ignore the layout: 0.5 did
    # not make them follow it (docs/learning.md, "The cloth's reach").
    free_run: float = 0.0
    # Free-run from the start (0..1): the share of minibatches whose first window (each
    # sequence's first seq_length steps, from the start pose: the cloth's whole reach)
    # runs free from its first step: every input command but the first is the network's
    # own. A random onset (free_run) mostly starts where the demonstrator's command has
    # already carried the arm to the layout's place; from the start pose the reach can
    # only find the object from the observations.
    free_run_start: float = 0.0
    # Weight of the state part of the PB-LSTM's training loss (1: the paper's MSE over all
    # of s and u). The predicted image latent dominates that loss, and the part of the
    # command that follows the object's place is a small share of it (docs/learning.md,
    # "The cloth's reach from the start pose"); below 1 the command counts more.
    state_loss_weight: float = 1.0
    # Onset weight (0: off, every target step weighs the same, the paper's MSE). At a stop
    # of the demonstrator (learning/stall_probe.py FindStops) the input command is still,
    # and the first ``onset_steps`` targets after it are the next motion's onset: the one
    # transition that the network cannot copy from its input command, since there the
    # command has not moved yet. Teacher-forced, those few steps are a small share of the
    # loss (4 % of the cloth's steps), and a network that copies the onset from the step
    # after it loses little; in closed loop its inputs only move when it moves, and it
    # stays at the stop for ever (the cloth's stall after the grasp, docs/learning.md "The
    # cloth's pull"). With w > 0 each such target step weighs 1 + w in the MSE (the mean
    # over the window is then a weighted mean): the keyframe weighting of Wen et al.
    # (ICML 2021, "Keyframe-Focused Visual Imitation Learning") against the copycat
    # problem, with the keyframes at the demonstrator's motion onsets. Nothing is hidden
    # from the inputs, unlike the command hold. ``onset_stops``: "all" the stops;
    # "grasp", those with the fingers closed at the stop's first step (StopSteps'
    # closed_only: the wait with the tab in the fingers before the pull); "body", those
    # whose onset does not move the fingers (not the close: with the finger-only command
    # hold the close is timed from memory, and weighted too it came before the hand had
    # settled at the tab).
    # ``onset_joints``: "all" weighs the whole target of an onset step (s and u); "body"
    # only the body joints' commands, the fingers' and the state's at weight 1 (the close's
    # finger targets weigh as without the weight, while the body's hold at the close and
    # its onsets, the pull's among them, weigh 1 + w; docs/learning.md "The onset weight on
    # the body's commands only").
    onset_weight: float = 0.0
    onset_steps: int = 2
    onset_stops: str = "all"
    onset_joints: str = "all"
    # Gradient norm clip.
    grad_clip: float = 1.0
    # Layout supervision of the image latent (0: off, the paper's autoencoder). With a
    # weight w > 0 the autoencoder's loss is the pixel MSE plus w times the MSE of its
    # first two latent numbers against the episode's object place (x, y of the first
    # object on its seed's layout, from the scenario; standardized over the training
    # episodes to (xy - mean) / (2 std)). Only the training reads the layout; at run time
    # the latent comes from the image alone. On the cloth the unsupervised latent held
    # the tab's place as a small part of its spread, below the PB-LSTM's input noise
    # (docs/learning.md, "The cloth's reach").
    layout_latent_weight: float = 0.0
    # What the supervised latent numbers stand for: "place" (the two above) or
    # "place_and_grasp_offset" (cloth episodes: also three numbers for the tab's offset
    # from the grasping hand's grasp point on each frame, learning/probe.py GraspOffsets,
    # squashed as 0.95 tanh(d / 10 cm)). The place says where the reach must go; the
    # offset is what the demonstrator servoes on at the tab (VisualServo), seen in the
    # image with the hand and the tab in one view, while the place must be read through a
    # head camera that moves with the hands.
    layout_latent_target: str = "place"

    # The grasp clock (learning/grasp_clock.py; 0: off, s is the paper's image latent and
    # wrenches): with a horizon h > 0 (s), s also gets per hand the time since its finger
    # command closed, rising from -1 to 1 over h seconds, read from the network's input
    # command (the recording's in training, the policy's own at run time). After the
    # cloth's grasp nothing else in the inputs changes, and some networks stall there
    # (docs/learning.md, "The cloth's pull"). The state hold does not hold it with the
    # observations; where it holds the finger commands, the clock is theirs (train.ClockHold).
    # Free-run windows would read the recorded clock beside the network's own commands,
    # so the two do not combine.
    grasp_clock_s: float = 0.0

    # Normalization: per-dimension std floor (after wrench scaling), for constant dims.
    std_floor: float = 1e-2
    # Wrench scaling before normalization: forces / force_scale (N), torques / torque_scale (N m).
    force_scale: float = 100.0
    torque_scale: float = 10.0

    # Skip unreadable episode files instead of failing.
    skip_invalid_episodes: bool = False
    # Drop each demonstration's idle lead-in (the frames before its joint command first
    # moves by idle_threshold rad, keeping idle_keep of them). While the robot stands
    # still, image and wrenches are constant and nothing tells the network when the
    # operator will start; trained on the lead-in it learns to wait, and in closed loop
    # (where its own output is fed back) it then waits for ever. Run time starts the
    # policy at rest, as the trimmed demonstrations start.
    trim_idle_start: bool = True
    idle_threshold: float = 0.01
    idle_keep: int = 1
    # Rest after the task: each demonstration's last frame (s and u) repeated this many
    # steps, so the network learns to stay at rest once the task is done. The recordings
    # stop about a second after the demonstrator does, and an autonomous run lasts
    # longer than that: without the rest a policy that had finished started the task
    # over (docs/learning.md).
    idle_end_steps: int = 30
    # Corrective episodes (wbil collect --policy): the label u_t+1 is the demonstrator's
    # command, which can lie far from the executed u_t (0.6 rad on a joint when the policy
    # was off). Trained as is, the network would learn to jump there in one step, faster
    # than any demonstration moved. With this set, each corrective target is taken from
    # the executed u_t towards the label by at most the demonstrations' largest step of
    # that joint (one 10 Hz step): correct at the demonstrator's own speed.
    limit_corrective_steps: bool = True
    # Corrective episodes: how the target is taken from the label (train.LimitCorrectiveSteps).
    # 1: the label itself (then step-limited as above): where the policy was far from
    # the demonstrator, every step is a largest-step jump toward it, and the network
    # learns to move at the demonstrations' top speed there. Below 1: the executed u_t
    # plus the label's own step plus this fraction of the remaining gap (a pull with a
    # time constant of about 0.1 s / gain).
    corrective_gain: float = 1.0
    # Write the figures (loss_curves.png, reconstructions.png, open_loop.png).
    figures: bool = True


@dataclass
class PolicyConfig:
    """How LoadPolicy's Policy chooses its parametric bias p.

    ``fixed``: p = ``pb`` (None: the mean of the training PBs). ``online``: start there
    and re-estimate p from the prediction error of the observed s over the last
    ``window`` steps (see Policy.UpdatePB).
    """

    pb_mode: str = "fixed"
    pb: list[float] | None = None
    # Online recognition: window length (steps), gradient steps per update, step size,
    # the largest change of p per gradient step, and how often (every N policy steps).
    window: int = 10
    iterations: int = 3
    step_size: float = 2.0
    max_step: float = 0.1
    update_every: int = 1
    # p stays within the training PBs' bounding box widened by this margin on each side.
    pb_margin: float = 0.5
    # torch threads for inference (None: leave torch's setting alone). One thread is
    # fastest for single-sample steps.
    num_threads: int | None = 1
