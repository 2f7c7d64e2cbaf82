# Simulator benchmarks (Google Benchmark): control step with a 64x64 render, render fps.
add_executable(bench_sim bench_sim.cpp)
target_link_libraries(bench_sim PRIVATE lvla::sim benchmark::benchmark lvla_dev_flags)
# Closed-loop evaluation: sequential against batched on 2 threads (plain main, wall-time medians).
add_executable(bench_eval bench_eval.cpp)
target_link_libraries(bench_eval PRIVATE lvla::sim lvla::lvla lvla_dev_flags)
