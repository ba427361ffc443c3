"""The demo room: generating the synthetic demo project, running every stage on it and scoring each against
its ground truth. The only place (with the tests) that reads the truth to score; production jobs in app/jobs
never import the synthetic world or its ground truth (tests/test_layers.py)."""
