"""The study: experiments over methods, users and seeds, their statistics and report, the same-belief
comparison of query generators, and the speed benchmarks."""
