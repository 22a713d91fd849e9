"""The experiment harness around the library: CLI, single runs, sweeps, reports,
benchmarks and the demo.

The library (everything in ``rsp_rllib`` outside this package: configs, RL modules,
connectors, learners, env runners, envs, metrics, nn) never imports from here;
``tests/test_package.py`` walks the imports to keep it so.
"""
