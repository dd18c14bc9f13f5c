# Filled in by issue 7 (deployment). See docs/deploy.md.
services: {}
