"""The served listening study: rater order and durable responses (responses.py), the web server (server.py),
the rater page (static/), and the score report (report.py). Built by app/jobs/study.py."""
