"""The MPI stages of the step: load measurement, the repartition decision, weighted RCB with
migration, and the ghost exchange. Built only when the run has more than one rank.

Every decision is taken from values that all ranks hold after one ``allgather``, so every rank
takes the same branch and no collective can deadlock (DESIGN 2.4).
"""

from __future__ import annotations

import math
import time

import numpy as np

from .. import compile_clock
from ..parallel.balance import (affine_weights, fastest_alone, imbalance, imbalance_due,
                                new_weights)
from ..pipeline import Stage, Trigger

# the timer buckets of the compute kernels: with the emulated slowdown's, the load that the
# balancer equalises
COMPUTE_KEYS = ("integrate_first", "contact_search", "history_remap", "contact_forces", "walls",
                "gravity", "integrate_final")


def clock_seconds(timers, clock: str) -> dict:
    """The timers' seconds per bucket on a load clock: process CPU time for ``cpu``, else
    wall time."""
    return timers.cpu_seconds if clock == "cpu" else timers.seconds


def compute_seconds(timers, clock: str = "wall") -> float:
    """Seconds of the compute kernels alone (the emulated slowdown left out)."""
    seconds = clock_seconds(timers, clock)
    return sum(seconds.get(k, 0.0) for k in COMPUTE_KEYS)


def kernel_seconds(timers, clock: str = "wall", work: float = 0.0, spin: bool = False) -> float:
    """Seconds spent in the kernels: wall time, or process CPU time (``clock: cpu``, for
    oversubscribed machines where wall time also measures the contention for cores). The
    emulated slowdown counts as kernel time: a sleep with its wall time on either clock, a
    spin (``spin``) on the clock of the kernels. With ``clock: work`` the load is ``work``,
    the rows and list entries the kernels have visited (see MeasureLoad)."""
    if clock == "work":
        return work
    slowdown = clock_seconds(timers, clock) if spin else timers.seconds
    return compute_seconds(timers, clock) + slowdown.get("emulated_slowdown", 0.0)


def _parallel_only(ctx):
    if ctx["size"] < 2:
        return False, "one rank"
    return True, f"{ctx['size']} ranks"


class MeasureLoad(Stage):
    """Per-rank kernel time since the last repartition (MPI waits excluded).

    ``parallel.load_clock: work`` (a test aid) counts instead the owned rows plus list
    entries of each step, times the slow factor, without sleeping: the balancer's response to
    unequal ranks free of the timing noise of a shared machine.
    """

    key = "measure_load"
    reads = ()
    writes = ("load",)

    @classmethod
    def needed(cls, scene, ctx):
        return _parallel_only(ctx)

    def setup(self, state, ctx):
        self.factor = float(ctx.scene.parallel.slow.get(ctx.rank, 1.0))
        self.clock = ctx.scene.parallel.load_clock
        ctx.spin = ctx.scene.parallel.slow_wait == "spin"
        ctx.work = 0.0
        ctx.load_base = kernel_seconds(ctx.timers, self.clock, ctx.work, ctx.spin)
        ctx.held = 0.0

    def run(self, state, ctx):
        # the particle-steps of the window: with insertion and outlets a rank's count
        # drifts from its weight between repartitions (balance.new_weights)
        ctx.held += state.particles.n_owned
        if self.clock == "work":
            nl = state.neighbours
            entries = nl.n_entries if nl is not None and nl.offsets.shape[0] else 0
            ctx.work += self.factor * (state.particles.n_owned + entries)
            ctx.load = ctx.work - ctx.load_base
            return
        ctx.load = kernel_seconds(ctx.timers, self.clock, spin=ctx.spin) - ctx.load_base


class EmulatedSlowdown(Stage):
    """The ``parallel.slow`` test aid (printed at start): a rank slowed by a factor f waits
    (f - 1) times its kernel time of the step, as a rank that much slower would; the wait
    counts as load. ``slow_wait: sleep`` frees the core meanwhile, as a slower machine of the
    rank's own would; ``spin`` keeps it busy on the load clock's time (process CPU time with
    ``load_clock: cpu``), as a slower rank would where ranks share cores: a sleeping rank
    would lend its core to the others and make them faster than they are.

    It runs at the end of the step's kernels, before the next collective: there the sleep
    overlaps the other ranks' kernels as a slower rank's own work would. Placed between two
    collectives of its own (the rebuild decision and the ghost exchange), it would add to the
    step instead, and a balanced run would look slower than the ranks' speeds allow.
    """

    key = "emulated_slowdown"
    reads = ()
    writes = ()

    @classmethod
    def needed(cls, scene, ctx):
        if ctx["size"] < 2:
            return False, "one rank"
        if not scene.parallel.slow:
            return False, "no rank slowed (parallel.slow)"
        if scene.parallel.load_clock == "work":
            return False, "load_clock work counts the slow factors without sleeping"
        return True, "test aid: ranks " + ", ".join(
            f"{r} x{f:g}" for r, f in sorted(scene.parallel.slow.items()))

    def setup(self, state, ctx):
        self.factor = float(ctx.scene.parallel.slow.get(ctx.rank, 1.0))
        self.clock = ctx.scene.parallel.load_clock
        self.spin = ctx.scene.parallel.slow_wait == "spin"
        self.last = compute_seconds(ctx.timers, self.clock)

    def run(self, state, ctx):
        now = compute_seconds(ctx.timers, self.clock)
        if self.factor > 1.0:
            wait = (self.factor - 1.0) * (now - self.last)
            if self.spin:
                clock = time.process_time if self.clock == "cpu" else time.perf_counter
                end = clock() + wait
                while clock() < end:
                    pass
            else:
                time.sleep(wait)
        self.last = now


# the stages whose extra work at a repartition step is the cost of repartitioning
REPARTITION_KEYS = ("rcb_migrate", "ghost_exchange", "contact_search", "history_remap")


class DecideRepartition(Stage):
    """Repartition when lambda exceeds the threshold (with hysteresis), at a fixed period, or
    (option) whenever the skin is used up; update the weights from the measured loads.
    Lambda is checked every ``check_every`` steps; and, when ``first_check`` comes sooner,
    at every step from ``first_check`` steps after the start until the first repartition, a
    check that finds the ranks balanced, or the first regular check: an imbalance the
    initial partition was made with (ranks of unequal speeds) is then corrected at the first
    step its cost has repaid the repartition, not up to ``check_every`` steps later.

    With ``cost_aware`` a repartition for lambda is made only if the imbalance, should it
    stay, would cost more than the last repartition did: L_max - L_avg, the time each rank
    waited on average for the slowest since the last repartition, scaled to the steps the
    new partition would serve (to the end of the run or the next period repartition; none
    at the last step), must exceed the time of the last repartition step's migration, ghost
    rebuild and contact search (slowest rank). Unless lambda is above the threshold over at
    least ``check_every`` steps, L_max - L_avg itself must exceed it too (D. M. Nicol
    and J. H. Saltz, IEEE Trans. Comput. 37 (1988) 1073), so noise does not buy
    repartitions: see ``demflow.parallel.balance``. Before the first repartition the
    set-up's ghost exchange, list build and remap stand for its cost. The cost is measured
    on the load clock, like the loads it is weighed against: with ``load_clock: cpu`` the
    processes' CPU time, not wall time that includes waiting for a core.
    """

    key = "decide_repartition"
    AFFINE_WINDOWS = 3       # the last windows the affine fit uses (the load moves)
    reads = ("load", "rebuild")
    writes = ("repartition", "rebuild", "weights")

    @classmethod
    def needed(cls, scene, ctx):
        return _parallel_only(ctx)

    def setup(self, state, ctx):
        self.cfg = ctx.scene.parallel.repartition
        self.clock = ctx.scene.parallel.load_clock
        # hysteresis: while converging (lambda has not yet fallen below threshold -
        # hysteresis since the last repartition) the lower level triggers; once balanced,
        # only lambda > threshold does, so noise near one level cannot make it oscillate
        self.balanced = False
        self.cost = 0.0             # time of the last repartition step (s), slowest rank
        # this rank's, measured the step after; before the first repartition, the set-up's
        # ghost exchange, list build and remap (known at the first step, after the set-up):
        # what any repartition costs at least, a migration coming on top, so that the first
        # check does not move particles for an imbalance of a few steps that costs less
        # (noise on equal ranks)
        self.local_cost = None
        self.cost_mark = None
        self.since = state.step     # the step of the last repartition (or the start)
        # (particles, s per step) of each rank over its last windows between
        # repartitions: the affine cost model's samples
        self.samples_n, self.samples_t = [], []
        # the initial partition knows nothing of the ranks' speeds: check early, at the
        # threshold itself (the loads of a few steps are noisy on equal ranks), and every
        # step after until the imbalance has cost what a repartition does (or a check finds
        # the ranks balanced); on equal ranks the L_max - L_avg of noise grows only as the
        # square root of the steps, so it seldom reaches that cost
        first = self.cfg.first_check
        self.first_check = state.step + first if 0 < first < self.cfg.check_every else -1
        self.early_end = state.step + self.cfg.check_every   # the early checks end before it
        # the mix against its fastest rank alone (fastest_alone): the wall clock and step
        # of the window's start, set at the first step (the set-up's compilation is no step)
        self.wall_mark = None
        self.advised = False
        self.solo = None            # the rank given every particle (fastest_alone: take)
        w = np.asarray(ctx.weights, dtype=np.float64)
        if self.cfg.may_take and np.count_nonzero(w) == 1 and w.shape[0] > 1:
            # the run starts with one rank holding every particle (parallel.weights, or a
            # run resumed from a checkpoint written after a take): that rank keeps them
            self.solo, self.advised = int(np.argmax(w)), True
        # fastest_alone: try: the rank tried alone, the mix's step before and the weights
        # the mix would have had then; those weights, to restore, where the trial lost
        self.trial = None
        self.restore = None
        ctx.advice = None
        state.repartition = False

    def _schedule(self, step: int, last_step: int, rebuild: bool):
        """(due_period, due_rebuild, early, check) of a step: whether a repartition is due
        for the period or the list build, whether the step is an early check, and whether
        this stage gathers the loads at it at all (the same on every rank)."""
        cfg = self.cfg
        # no repartition at the last step, for any cause: the partition would serve no step
        # (a resumed run makes its own for its ranks; lambda's rule sees this as ahead = 0)
        serves = step < last_step
        due_period = serves and cfg.period > 0 and step % cfg.period == 0
        due_rebuild = serves and cfg.on_rebuild and rebuild
        # early: no repartition yet, lambda not yet below the lower level, and (after the
        # first) only where a repartition for lambda can change the shares; none while one
        # rank holds every particle (a resumed take), where lambda measures nothing to mend
        early = self.solo is None and (
            step == self.first_check
            or (0 <= self.first_check < step < self.early_end and cfg.weighted
                and self.since < self.first_check and not self.balanced))
        # a trial alone (fastest_alone: try) ends a check interval after it began, also
        # where it began between regular checks
        trial_end = self.trial is not None and step == self.trial["end"]
        check = (due_period or due_rebuild or step % cfg.check_every == 0 or early
                 or trial_end)
        return due_period, due_rebuild, early, check

    def checks_at(self, step: int, last_step: int) -> bool:
        """Whether this stage gathers the loads at ``step`` (a later step, no list build
        assumed; its schedule changes only at a check): the steps alone end before it."""
        return self._schedule(step, last_step, False)[3]

    def _cost_clock(self, ctx) -> float:
        seconds = clock_seconds(ctx.timers, self.clock)
        return sum(seconds.get(k, 0.0) for k in REPARTITION_KEYS)

    def run(self, state, ctx):
        cfg, step = self.cfg, state.step
        if self.wall_mark is None:
            # the window's first step is the one after the last repartition (or the start)
            # on every rank, also on one that slept through the steps a rank ran alone and
            # marks its clock later (the gathered wall seconds take the longest)
            self.wall_mark = (time.perf_counter(), self.since + 1,
                              compile_clock.clock().seconds)
        if self.local_cost is None:
            prime = ctx.prime_cpu_seconds if self.clock == "cpu" else ctx.prime_seconds
            self.local_cost = sum(prime.get(k, 0.0) for k in REPARTITION_KEYS)
        if self.cost_mark is not None:      # the repartition step has run since the mark
            self.local_cost = self._cost_clock(ctx) - self.cost_mark
            self.cost_mark = None
        due_period, due_rebuild, early, check = self._schedule(step, ctx.last_step,
                                                               state.rebuild)
        state.repartition = False
        if not check:
            return
        affine = cfg.weighted and cfg.cost_model == "affine"
        # the wall seconds of the window, and this rank's compilation inside it (a rank
        # that has just taken every particle may compile kernels of its new sizes)
        own = (ctx.load, self.local_cost, float(state.particles.n_owned),
               time.perf_counter() - self.wall_mark[0],
               compile_clock.clock().seconds - self.wall_mark[2], float(ctx.held))
        gathered = np.array(ctx.comm.allgather(own))
        loads = gathered[:, 0]
        self.cost = float(gathered[:, 1].max())      # the last repartition's, slowest rank
        solo_now = self._fastest_alone(state, ctx, gathered)
        lam = imbalance(loads)
        ctx.lam, ctx.loads = lam, loads
        ctx.lambda_log.append((step, lam))
        low = cfg.imbalance_threshold - cfg.hysteresis
        # unweighted shares are equal whatever the loads: a repartition for lambda could not
        # change them, only migrate particles for nothing
        # the work clock counts entries, not seconds: no repartition cost to weigh against
        level = cfg.imbalance_threshold if self.balanced or early else low
        # the steps a new partition would serve: to the end of the run, or to the next
        # period repartition (which makes its own); ahead of those run on the present one
        horizon = ctx.last_step
        if cfg.period > 0:
            horizon = min(horizon, (step // cfg.period + 1) * cfg.period)
        run_so_far = step - self.since
        ahead = (horizon - step) / run_so_far if run_so_far > 0 else math.inf
        # above the threshold over a full check interval (never at an early check): an
        # imbalance, not noise; loads of fewer steps can be noise: 2 equal ranks on 2 cores
        # showed 0.16 after 5 steps in one run of 4, and 4 emulated unequal ranks 0.145
        # over the 14 steps after a good first correction
        persistent = lam > cfg.imbalance_threshold and run_so_far >= cfg.check_every
        # once one rank holds everything, lambda measures nothing the shares could mend
        due_lambda = cfg.weighted and self.solo is None and imbalance_due(
            loads, level, self.cost, cfg.cost_aware and self.clock != "work", ahead,
            persistent)
        ctx.repartition_cost = self.cost
        if lam < low:
            self.balanced = True
        if (self.solo is not None and not solo_now
                and gathered[self.solo, 2] == gathered[:, 2].sum()):
            # the rank taken alone holds every particle: a repartition would move none (the
            # gathered counts are every rank's, so every rank skips it alike)
            due_period = due_rebuild = False
        if not (due_period or due_rebuild or due_lambda or solo_now):
            return
        if due_lambda:
            self.balanced = False
        if self.solo is not None:
            ctx.weights = np.where(np.arange(ctx.size) == self.solo, 1.0, 0.0)
        elif self.restore is not None:       # a trial alone lost: the mix it interrupted
            ctx.weights, self.restore = self.restore, None
        elif cfg.weighted:
            ctx.weights = self._weights(ctx, loads, gathered[:, 2] if affine else None,
                                        run_so_far, gathered[:, 5])
        ctx.history_log.append((step, lam, loads.tolist(), ctx.weights.tolist()))
        ctx.load_base = kernel_seconds(ctx.timers, self.clock, ctx.work, ctx.spin)
        ctx.load = 0.0
        ctx.held = 0.0
        self.since = step
        # the next window's wall clock starts at the next step: this step's migration, ghost
        # rebuild and list build are the repartition's cost, no step of the new partition
        self.wall_mark = None
        self.cost_mark = self._cost_clock(ctx)
        state.repartition = True
        state.rebuild = True

    def _fastest_alone(self, state, ctx, gathered) -> bool:
        """Whether the mix is slower than its fastest rank alone would be (on the gathered
        loads, particles and wall seconds, the same on every rank, so the same answer):
        said once, on rank 0; with ``fastest_alone: take`` (weighted) that rank is given
        every particle now, where the estimated saving over the steps left repays the last
        repartition's cost; with ``try`` it is given them for a check interval already where
        its estimate is within ``try_factor`` of the mix's step, and the step a check
        interval later ends the trial (:meth:`_end_trial`). Judged at every check from
        ``first_check`` steps after the last repartition on (``check_every`` without early
        checks). True where a repartition for it is due."""
        cfg = self.cfg
        steps = state.step - self.wall_mark[1]
        # judged from the first check on (first_check steps), not only after check_every: a
        # GPU rank beside a few CPU cores waits for them at every mixed step (the hopper's
        # 100 mixed steps cost a take 1.4 s of a 7 s run on an H200); a trial, though, is
        # measured over a whole check interval
        early = 0 < cfg.first_check < cfg.check_every and self.trial is None
        window = cfg.first_check if early else cfg.check_every
        if (cfg.fastest_alone == "off" or self.clock == "work" or steps < 1
                or state.step - self.since < window):
            return False
        # the present partition's wall step; the ranks move in step, so one rank's
        # compilation is every rank's wait: the longest is no step's work
        step_s = max(float(gathered[:, 3].max() - gathered[:, 4].max()), 0.0) / steps
        if self.trial is not None:
            return self._end_trial(state, ctx, step_s)
        if self.advised:
            return False
        trying = cfg.fastest_alone == "try"
        found = fastest_alone(gathered[:, 2], gathered[:, 0], state.step - self.since,
                              step_s * (cfg.try_factor if trying else 1.0))
        if found is None:
            return False
        rank, alone = found
        self.advised = True
        # a trial needs the steps to measure the rank alone and to gain from it after
        # and taking must repay the move: the estimated saving over the steps left, (mix -
        # alone) a step, at least the last repartition's cost (before the first, the set-up's
        # ghost exchange, list build and remap: less than a move of most particles costs)
        left = ctx.last_step - state.step
        serves = (left > 2 * cfg.check_every if trying
                  else left > 0 and (step_s - alone) * left >= self.cost)
        take = cfg.may_take and serves
        n_total = int(gathered[:, 2].sum())
        ctx.advice = {"step": state.step, "rank": rank, "alone_step_s": alone,
                      "mix_step_s": step_s, "taken": take}
        if take and trying:
            ctx.advice["trial"] = True
            # the weights this check would have given the mix, kept for its return
            affine = cfg.cost_model == "affine"
            weights = self._weights(ctx, gathered[:, 0], gathered[:, 2] if affine else None,
                                    state.step - self.since, gathered[:, 5])
            self.trial = {"rank": rank, "mix_step_s": step_s, "weights": weights,
                          "end": state.step + cfg.check_every}
        if ctx.rank == 0 and ctx.echo is not None:
            head = (f"parallel: at step {state.step:,} rank {rank} alone would take about "
                    f"{alone * 1e3:.3g} ms a step for all {n_total:,} particles at its "
                    f"measured speed; this mix of {ctx.size} ranks takes "
                    f"{step_s * 1e3:.3g} ms (waits and exchanges included). ")
            if take and trying:
                tail = (f"Rank {rank} now holds every particle for {cfg.check_every} steps, "
                        "to measure it alone (parallel.repartition.fastest_alone: try).")
            elif take:
                tail = (f"Rank {rank} now holds every particle (parallel.repartition."
                        "fastest_alone: take).")
            else:
                start = [1 if r == rank else 0 for r in range(ctx.size)]
                tail = (f"Run the scene on rank {rank}'s device alone, start it there "
                        f"(parallel.weights: {start} with fastest_alone: take), or set "
                        "parallel.repartition.fastest_alone: take.")
            ctx.echo(head + tail)
        if take:
            self.solo = rank
        return take

    def _end_trial(self, state, ctx, alone_step: float) -> bool:
        """The trial of ``fastest_alone: try`` has run a check interval: the rank alone keeps
        every particle where its measured wall step is at most the mix's before the trial
        (the same gathered numbers on every rank, so the same answer); else the mix's
        weights of the trial's start are restored. True where a repartition is due."""
        trial, self.trial = self.trial, None
        kept = alone_step <= trial["mix_step_s"]
        ctx.advice.update({"trial_step_s": alone_step, "trial_end": state.step,
                           "kept": kept})
        if ctx.rank == 0 and ctx.echo is not None:
            ctx.echo(f"parallel: at step {state.step:,} rank {trial['rank']} alone took "
                     f"{alone_step * 1e3:.3g} ms a step against the mix's "
                     f"{trial['mix_step_s'] * 1e3:.3g} ms: "
                     + ("it keeps every particle." if kept else
                        "the mix is restored, with the weights of the trial's start."))
        if kept:
            return False
        self.solo = None
        self.restore = trial["weights"]
        return True

    def _weights(self, ctx, loads, owned, steps, held):
        """The next weights: the affine cost model's where it can fit (the same samples on
        every rank, so the same weights), else the proportional rule's on the particle-steps
        each rank ``held``."""
        cfg = self.cfg
        if owned is not None and steps > 0:
            self.samples_n.append(owned)
            self.samples_t.append(loads / steps)
            del self.samples_n[:-self.AFFINE_WINDOWS], self.samples_t[:-self.AFFINE_WINDOWS]
            w = affine_weights(ctx.weights, np.array(self.samples_n), np.array(self.samples_t))
            if w is not None:
                return w
        return new_weights(ctx.weights, loads, cfg.alpha, held)


class OnRepartition(Trigger):
    def __call__(self, state, ctx):
        return getattr(state, "repartition", False)

    def __repr__(self):
        return "on repartition"


class RcbMigrate(Stage):
    """Weighted RCB cuts from the rank weights; particles and their history migrate."""

    key = "rcb_migrate"
    reads = ("x", "gid", "weights", "neighbours")
    writes = ("particles", "neighbours", "boxes")
    trigger = OnRepartition()
    device_aware = True     # a GPU rank moves only the leaving rows through the host

    @classmethod
    def needed(cls, scene, ctx):
        return _parallel_only(ctx)

    @staticmethod
    def _warm_cuts():
        """Compile the bisection's host kernels (every rank, a GPU rank too, finds its cuts
        on the host) for the float64 positions that the bisection reads, on no rows."""
        from ..kernels.cells import column_at, row_bounds, split_below

        none = np.zeros(0, dtype=np.int64)
        x = np.zeros((0, 3))
        row_bounds(x, none)
        coord = column_at(x, none, 0)
        split_below(coord, 0, 0, 0.0, coord)

    def warm(self, state, ctx):
        """Compile the host kernels that pack the migrating rows and flag their contact
        states, and those of the cuts, on no rows: else the first repartition would carry
        their compilation (0.1 s and more on a fresh cache), on every rank that waits for
        it."""
        from ..kernels.cells import flag_set_rows, pack_field
        from ..state import Particles, bit_view, packed_fields

        self._warm_cuts()
        p = state.particles
        none = np.zeros(0, dtype=np.int64)
        flags = np.zeros(0, dtype=np.int8)
        out = np.zeros((0, p.row_width(Particles.MIGRATING)))
        for _, a, _ in packed_fields(p.per_particle_arrays(), Particles.MIGRATING):
            pack_field(none, a, 0, out.view(np.int64) if a.dtype.kind in "iu" else out)
        for _, a, _ in packed_fields(p.per_particle_arrays(), Particles.CONTACT_STATE):
            flag_set_rows(none, bit_view(a), flags)

    def warm_device(self, state, ctx):
        """Compile the kernels that flag and scatter the contact states and gather the stored
        springs (the device kernels a migration launches that the set-up's list build and
        ghost exchange do not): else the first repartition would carry their compilation,
        on every rank that waits for it; and the cuts' host kernels."""
        from ..kernels import cuda as k
        from ..state import Particles, bit_view, packed_fields

        self._warm_cuts()
        d = state.device
        # the contact states' flags and scatter, per field type, on no rows
        none = d.cuda.device_array(1, dtype=np.int64)
        flags = d.cuda.device_array(1, dtype=np.int8)
        src = d.cuda.device_array((1, 1))
        for _, a, _ in packed_fields(d.arrays, Particles.CONTACT_STATE):
            k.flag_set_rows[1, k.THREADS](0, none, bit_view(a), flags)
            k.unpack_column_at[1, k.THREADS](0, src.view(np.int64) if a.dtype.kind in "iu"
                                             else src, 0, none, a)
        nl = d.neighbours
        if nl is None:
            return
        empty = d.cuda.device_array(1, dtype=np.int64)
        k.count_stored[1, k.THREADS](0, nl.offsets, nl.spring, empty)
        k.gather_stored[1, k.THREADS](0, nl.offsets, nl.nbr_gid, nl.spring, empty, empty, empty,
                                      d.cuda.device_array((1, 3), dtype=nl.spring.dtype))

    def run(self, state, ctx):
        from ..parallel.migrate import migrate, stored_springs
        from ..parallel.rcb import weighted_rcb

        d = state.device
        skin = state.neighbours.skin if state.neighbours is not None else ctx.skin
        if d is None:
            rows, springs = state.particles, stored_springs(state.neighbours)
        else:
            from ..device import DeviceRows

            if d.host_dirty:
                d.upload(state)
            rows, springs = DeviceRows(d, state.particles), d.stored_springs()
        n = rows.n_owned
        t0 = time.perf_counter()
        part = weighted_rcb(ctx.comm, rows.owned("x"), np.ones(n), rows.owned("gid"),
                            ctx.weights, ctx.scene.domain.lo, ctx.scene.domain.hi,
                            axes=ctx.rcb_axes)
        ctx.boxes, ctx.rcb_axes = part.boxes, part.axes
        t1 = time.perf_counter()
        sent = int(np.count_nonzero(part.dest != ctx.rank))
        phases, volume = {}, {}
        state.neighbours = migrate(ctx.comm, rows, springs, part.dest, ctx.history, state.step,
                                   skin, phases, volume)
        t2 = time.perf_counter()
        if d is not None:
            d.set_neighbours(state.neighbours)
            phases["history_upload"] = time.perf_counter() - t2
        # this rank's share of the repartition's cost (balance.json): the cuts, then the
        # exchange with its waits (and its phases); the ghost rebuild and list build after
        # it are timed apart
        ctx.migration_log.append({"step": state.step, "cuts_s": t1 - t0,
                                  "migrate_s": time.perf_counter() - t1, "sent": sent,
                                  "owned": rows.n_owned, "phases": phases,
                                  "sent_bytes": volume["bytes"],
                                  "contact_rows": volume["contact_rows"]})


class GhostExchange(Stage):
    """Ghosts chosen at rebuilds (full rows); x, v, omega refreshed on every other step. With
    periodic axes the ghosts include the images, also on one rank (which sends to itself)."""

    key = "ghost_exchange"
    reads = ("x", "v", "omega")
    writes = ("ghosts",)
    device_aware = True     # a GPU rank moves only the ghost rows between steps

    @classmethod
    def needed(cls, scene, ctx):
        if ctx.get("periodic"):
            why = "periodic images" + (f" and {ctx['size']} ranks" if ctx["size"] > 1 else "")
            return True, why
        return _parallel_only(ctx)

    def setup(self, state, ctx):
        from ..parallel.ghosts import GhostExchanger

        self.exchanger = GhostExchanger(ctx.comm, 2.0 * ctx.r_max + ctx.skin, ctx.periodic)
        state.permute_hooks.append(self.exchanger.permuted)
        ctx.ghosts = self.exchanger
        # a GPU rank's device buffers of the send lists, made again when these change
        self._rows_version = self._images_version = None
        self._room = (-1, -1)       # rows the refresh's staging buffers hold (out, in)

    def warm(self, state, ctx):
        self.exchanger.warm(state.particles)

    def run(self, state, ctx):
        d = state.device
        t0, k0 = time.perf_counter(), compile_clock.clock().seconds
        if d is None:
            if state.rebuild:
                self.exchanger.rebuild(state.particles)
            else:
                self.exchanger.refresh(state.particles)
        elif state.rebuild:        # new ghost sets and sizes: only the sent rows cross
            from ..device import DeviceRows

            if d.host_dirty:
                d.upload(state)
            self.exchanger.rebuild(DeviceRows(d, state.particles))
            d.synchronize()
        else:
            self._refresh_on_device(state, d)
        if not ctx.priming:        # the time loop's share, as the stage's timer books it
            # (compilation inside the stage is booked apart, as the pipeline does)
            spent = time.perf_counter() - t0 - (compile_clock.clock().seconds - k0)
            ex = self.exchanger
            ex.seconds["rebuilds" if state.rebuild else "refreshes"] += spent
            if state.rebuild:
                ex.seconds["rebuild_selection"] += ex.last_selection

    def _refresh_on_device(self, state, d):
        """Pack the sent rows' x, v, omega on the device, exchange only those, unpack the
        received ghosts into place on the device."""
        from numba import cuda

        from ..kernels import cuda as k

        ex = self.exchanger
        if ex.idle:
            return
        if d.host_dirty:
            d.upload(state)
        if ex.comm.size == 1:
            self._images_on_device(d, ex)
            return
        if self._rows_version != ex.version:
            # the send and receive sets change only at rebuilds: so do these buffers
            rows = ex.send_rows()
            self._n_send = len(rows)
            self._n_recv = int(ex.recv_counts.sum())
            self._rows = cuda.to_device(rows if len(rows) else np.zeros(1, dtype=np.int64))
            self._staging(self._n_send, self._n_recv)
            self._rows_version = ex.version
        a = d.arrays
        n_send, n_recv = self._n_send, self._n_recv
        t0 = time.perf_counter()
        if n_send:
            k.pack_ghost_rows[k.blocks(n_send), k.THREADS](
                n_send, self._rows, a["x"], a["v"], a["omega"], self._send_dev)
            self._send_dev[:n_send].copy_to_host(self._send_host[:n_send])
        ex.shift_positions(self._send_host[:n_send], 0)     # periodic images
        t1 = time.perf_counter()
        ex.exchange_rows(self._send_host[:n_send], 9, self._recv_host)
        t2 = time.perf_counter()
        if n_recv:
            self._recv_dev[:n_recv].copy_to_device(self._recv_host[:n_recv])
            k.unpack_ghost_rows[k.blocks(n_recv), k.THREADS](
                n_recv, d.n_owned, self._recv_dev, a["x"], a["v"], a["omega"])
        d.device_dirty = True
        # no synchronisation: the contact kernel queues behind the unpack (the copies from
        # and into page-locked memory return when done; the unpack kernel's time falls to
        # the next device stage's clock)
        # the download waits for the kernels queued before it (the first half-step's)
        ex.seconds["refresh_download"] += t1 - t0
        ex.seconds["refresh_collective"] += t2 - t1
        ex.seconds["refresh_upload"] += time.perf_counter() - t2

    def _staging(self, n_send: int, n_recv: int) -> None:
        """The step refresh's buffers for n_send rows out and n_recv in (9 float64 each):
        on the device, and on the host in page-locked memory, which the copies between them
        move at the bus's speed (pageable memory goes through the driver's staging copy, a
        few times slower; the rows cross twice a step). Kept while they are large enough,
        with room for a quarter more, since the counts change at every rebuild."""
        from numba import cuda

        from ..state import rows_with_room

        room = self._room
        if n_send > room[0]:
            cap = max(rows_with_room(n_send, n_send), 16)     # 16 where none yet
            self._send_dev = cuda.device_array((cap, 9), dtype=np.float64)
            self._send_host = cuda.pinned_array((cap, 9), dtype=np.float64)
            room = (cap, room[1])
        if n_recv > room[1]:
            cap = max(rows_with_room(n_recv, n_recv), 16)
            self._recv_dev = cuda.device_array((cap, 9), dtype=np.float64)
            self._recv_host = cuda.pinned_array((cap, 9), dtype=np.float64)
            room = (room[0], cap)
        self._room = room

    def _images_on_device(self, d, ex):
        """One rank: its periodic images of its own rows, written on the device by one kernel
        (no copy to the host and back)."""
        from numba import cuda

        from ..kernels import cuda as k

        if self._images_version != ex.version:     # never empty: an idle exchange returned
            rows = ex.send_rows()
            self._n_images = len(rows)
            self._image_rows = cuda.to_device(rows)
            self._image_shift = cuda.to_device(np.ascontiguousarray(ex.send_shift,
                                                                    dtype=np.float64))
            self._images_version = ex.version
        a = d.arrays
        k.copy_images[k.blocks(self._n_images), k.THREADS](
            self._n_images, self._image_rows, self._image_shift, d.n_owned, a["x"], a["v"],
            a["omega"])
        d.device_dirty = True

    def warm_device(self, state, ctx):
        """Compile the step refresh's kernels: the priming evaluation rebuilds the ghosts,
        so the first step of the loop would otherwise compile them (with every rank waiting
        for it)."""
        from numba import cuda

        from ..kernels import cuda as k

        a = state.device.arrays
        none = cuda.to_device(np.zeros(1, dtype=np.int64))
        if self.exchanger.comm.size == 1:       # the images' kernel
            k.copy_images[1, k.THREADS](0, none, cuda.to_device(np.zeros((1, 3))), 0, a["x"],
                                        a["v"], a["omega"])
            return
        self._staging(0, 0)
        k.pack_ghost_rows[1, k.THREADS](0, none, a["x"], a["v"], a["omega"], self._send_dev)
        k.unpack_ghost_rows[1, k.THREADS](0, 0, self._recv_dev, a["x"], a["v"], a["omega"])
