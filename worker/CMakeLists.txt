# worker: arrives with a later issue (see README.md, Roadmap).
