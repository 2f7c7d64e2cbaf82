# Tests of the bundled MuJoCo xArm7 environment (lvla::sim). One executable, one translation unit
# plus the shared Catch2 main; every case is tagged [sim].
add_executable(lvla_sim_tests test_sim.cpp $<TARGET_OBJECTS:lvla_catch_main>)
target_link_libraries(lvla_sim_tests PRIVATE lvla::sim lvla::lvla Catch2::Catch2 lvla_dev_flags)
add_test(NAME sim COMMAND lvla_sim_tests "[sim]")
# OpenMP threads would only compete with the parallel ctest jobs on small images.
set_tests_properties(sim PROPERTIES ENVIRONMENT "OMP_NUM_THREADS=1")
