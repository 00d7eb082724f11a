"""The job's progress lines: done/total, elapsed and ETA for the stage and the job, estimated from the
finished trials of the same kind (sweeps/progress.py), on a clock the test sets."""

from sweeps.progress import SKIP, JobProgress, duration


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_the_eta_comes_from_trials_of_the_same_kind_over_the_cores():
    clock = Clock()
    job = JobProgress(cpus=2, clock=clock)
    job.plan("x:prepare", ["data", "pretrain sac-lag", "pretrain ipo"], label="prepare")
    job.plan("x:online", ["online apdt", "online apdt", "online dt", SKIP], label="online")
    job.trial_started("x:prepare", 0)
    job.trial_started("x:prepare", 1)
    clock.now = 10.0
    job.trial_finished("x:prepare", 1)  # a pre-training took 10 s
    job.trial_started("x:prepare", 2)
    # prepare: the data trial is guessed from the family "data" (none), then from its stage: 10 s, of
    # which 10 s have passed -> 0; ipo from the family "pretrain": 10 s -> max(10 / 2, 10) = 10 s.
    # online: no online trial has finished, so no guess (a pre-training's 10 s says nothing about it),
    # and the job's ETA is prepare's 10 s as a lower bound; the skip, there already, counts as done: job 2/7
    assert job.line("x:prepare") == "[prepare 1/3, 0m10s, ETA 0m10s | job 2/7, 0m10s, ETA >0m10s]"
    clock.now = 40.0
    job.trial_finished("x:prepare", 0)  # the data took 40 s
    job.trial_finished("x:prepare", 2)  # ipo took 30 s
    job.trial_started("x:online", 0)
    job.trial_started("x:online", 3)
    clock.now = 41.0
    job.trial_finished("x:online", 3)  # the skip, done from the start: not counted twice, no duration
    job.trial_started("x:online", 1)
    clock.now = 46.0
    job.trial_finished("x:online", 0)  # apdt took 6 s
    # left: apdt (started 5 s ago, 6 s each -> 1 s) and dt (family "online": 6 s): 7 / 2 = 3.5, at least
    # the longest, 6 s -> 6 s for the stage and the job
    assert job.line("x:online") == "[online 2/4, 0m06s, ETA 0m06s | job 5/7, 0m46s, ETA 0m06s]"


def test_no_estimate_before_any_trial_finished():
    clock = Clock()
    job = JobProgress(cpus=2, clock=clock)
    job.plan("x:online", ["online apdt", "online dt"], label="online")
    job.trial_started("x:online", 0)
    clock.now = 3.0
    assert job.line("x:online") == "[online 0/2, 0m03s, ETA ? | job 0/2, 0m03s, ETA ?]"
    assert job.summary() == "2 trials in 1 stage"


def test_durations_read_as_minutes_or_hours():
    assert [duration(None), duration(7.4), duration(125), duration(3725)] == ["?", "0m07s", "2m05s", "1h02m"]


def test_a_resumed_job_counts_what_is_there_and_guesses_a_stage_only_from_its_own_kind():
    clock = Clock()
    job = JobProgress(cpus=2, clock=clock)
    job.plan("x:prepare", [SKIP, SKIP, SKIP], label="prepare")  # everything cached by an earlier call
    job.plan("x:pretrain", [SKIP, "pretrain apdt", "pretrain dt"], label="pretrain")
    job.plan("x:online", ["online apdt"] * 4, label="online")
    assert job.line("x:prepare") == "[prepare 3/3, 0m00s, ETA 0m00s | job 4/10, 0m00s, ETA ?]"
    job.trial_started("x:pretrain", 1)
    job.trial_started("x:pretrain", 2)
    clock.now = 600.0
    job.trial_finished("x:pretrain", 1)  # 10 min
    # pretrain: dt from the family, 600 s, all of it passed -> 0; online: nothing to go on -> ?
    assert job.line("x:pretrain") == "[pretrain 2/3, 10m00s, ETA 0m00s | job 5/10, 10m00s, ETA ?]"
    clock.now = 700.0
    job.trial_finished("x:pretrain", 2)
    job.trial_started("x:online", 0)
    job.trial_started("x:online", 1)
    clock.now = 720.0
    job.trial_finished("x:online", 0)  # 20 s: the other three 20 s each, one of them running for 20 s
    assert job.line("x:online") == "[online 1/4, 0m20s, ETA 0m20s | job 7/10, 12m00s, ETA 0m20s]"


def test_an_online_run_is_never_guessed_from_a_pretraining_of_its_own_stage():
    """The stage that makes the sequence models also runs their online cells after them: a 10-minute
    pre-training says nothing about a 20-second online run, so until one finishes the ETA is `?`."""
    clock = Clock()
    job = JobProgress(cpus=2, clock=clock)
    job.plan("x:pretrain", ["pretrain apdt", "online apdt", "online hover-oldest"], label="pretrain")
    job.trial_started("x:pretrain", 0)
    clock.now = 600.0
    job.trial_finished("x:pretrain", 0)
    assert job.line("x:pretrain") == "[pretrain 1/3, 10m00s, ETA ? | job 1/3, 10m00s, ETA ?]"
    job.trial_started("x:pretrain", 1)
    job.trial_started("x:pretrain", 2)
    clock.now = 620.0
    job.trial_finished("x:pretrain", 2)  # 20 s; apdt's online run from the family: 20 s, all passed -> 0
    assert job.line("x:pretrain") == "[pretrain 2/3, 10m20s, ETA 0m00s | job 2/3, 10m20s, ETA 0m00s]"


def test_a_cached_models_own_clock_and_the_row_it_modifies_give_an_eta_before_any_trial_finishes():
    """A sweep that reuses another's models (`ablation-apdt` in `paper`'s folder) starts its pre-training
    with only new kinds of trial: the cached `apdt`'s own clock stands in for `apdt-flat`, the row that
    modifies it, and for the family until a trial of this job finishes."""
    clock = Clock()
    job = JobProgress(cpus=2, clock=clock)
    job.plan("x:pretrain", [SKIP, "pretrain apdt-flat", "pretrain apdt-flat", "pretrain apdt-no-prompt"],
             label="pretrain")
    job.record("pretrain apdt", 600.0)  # the skip: a model made before, in 600 s
    job.relate("pretrain apdt-flat", "pretrain apdt")
    job.trial_started("x:pretrain", 1)
    job.trial_started("x:pretrain", 2)
    clock.now = 100.0
    # flat 600 - 100 twice, no-prompt (unrelated) from the family's records: 600 -> 1 600 / 2 = 800 s
    assert job.line("x:pretrain") == "[pretrain 1/4, 1m40s, ETA 13m20s | job 1/4, 1m40s, ETA 13m20s]"
    clock.now = 400.0
    job.trial_finished("x:pretrain", 1)  # 400 s: this job's own trial now outweighs the records
    # flat: its own kind, 400 s, all passed -> 0; no-prompt from the family's finished trials: 400 s
    assert job.line("x:pretrain") == "[pretrain 2/4, 6m40s, ETA 6m40s | job 2/4, 6m40s, ETA 6m40s]"
    assert job.durations["pretrain apdt"] == []  # a record is never a finished trial of the job
    job.relate("pretrain apdt-pointer-flat", "pretrain apdt-pointer")  # up the chain of rows it modifies
    job.relate("pretrain apdt-pointer", "pretrain apdt")
    assert job.estimate("pretrain apdt-pointer-flat") == 600.0


def test_where_only_some_remaining_trials_have_an_estimate_the_eta_is_their_time_as_a_lower_bound():
    """The stage that pre-trains also runs online cells, which nothing estimates before one finishes: the
    ETA is then the pre-trainings' time, marked as at least that (`>`), not `?` for the whole stage."""
    clock = Clock()
    job = JobProgress(cpus=2, clock=clock)
    job.plan("x:pretrain", ["pretrain apdt-flat", "pretrain apdt-flat", "online apdt-flat"], label="pretrain")
    job.record("pretrain apdt", 600.0)
    job.relate("pretrain apdt-flat", "pretrain apdt")
    job.trial_started("x:pretrain", 0)
    clock.now = 60.0
    # 540 + 600 over 2 cores = 570 s, at least the 600 s of the one not started: 10 min, and more
    assert job.line("x:pretrain") == "[pretrain 0/3, 1m00s, ETA >10m00s | job 0/3, 1m00s, ETA >10m00s]"


def test_an_interrupt_names_apart_the_trials_the_plan_found_done():
    """The 9/70 of the last progress line and the interrupt's count agree: of the 66 trials Tune had not
    finished, 5 were cached models (skips in the plan), so 61 are left to do."""
    from sweeps.launcher import unfinished_words

    job = JobProgress(2, clock=lambda: 0.0)
    job.plan("e:pretrain", [SKIP] * 5 + ["pretrain apdt"] * 65)
    for index in range(5, 9):  # four trained in this leg
        job.trial_started("e:pretrain", index)
        job.trial_finished("e:pretrain", index)
    left = list(range(5)) + list(range(9, 70))
    assert unfinished_words(left, job.stages["e:pretrain"]) == (
        "61 trials unfinished (and 5 found done, which Tune had not yet reached)")
    assert unfinished_words(list(range(9, 70)), job.stages["e:pretrain"]) == "61 trials unfinished"
    assert unfinished_words([3], None) == "1 trial unfinished"
    assert unfinished_words([0, 1], job.stages["e:pretrain"]) == (
        "only 2 trials found done, which Tune had not yet reached")
