# service: arrives with a later issue (see README.md, Roadmap).
