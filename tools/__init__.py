"""The harness `hil`: scenarios, runner, world log, replay, report, benchmarks."""
