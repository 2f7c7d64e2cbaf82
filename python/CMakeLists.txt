# The Python extension module `lvla` (pybind11): lvla.sim, lvla.Policy, lvla.lora, lvla.lifelong.
# Built into <build>/python (PYTHONPATH=<build>/python), installed by `cmake --install` into
# LVLA_PYTHON_INSTALL_DIR (default: the interpreter's site-packages). Two translation units:
# module.cpp (the module, the simulator, the adapters) and learning.cpp (the policy, the stream).
pybind11_add_module(lvla_python MODULE NO_EXTRAS src/module.cpp src/learning.cpp)
set_target_properties(lvla_python PROPERTIES
  OUTPUT_NAME lvla
  LIBRARY_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/python)
target_include_directories(lvla_python PRIVATE ${PROJECT_SOURCE_DIR}/apps)  # pipeline.hpp: the stream's glue
# lvla_dev_flags: the flags of the C++ programs (-march=native among them), so that the module
# computes what they compute, bit for bit (tests/python/test_policy.py checks it).
target_link_libraries(lvla_python PRIVATE lvla::lvla lvla::sim lvla_dev_flags)
install(TARGETS lvla_python LIBRARY DESTINATION ${LVLA_PYTHON_INSTALL_DIR} COMPONENT python)
# Its type stubs, read off the module after every link (python/stubgen.py): the PEP 561 stub-only
# package lvla-stubs beside it, here and where it is installed, for type checkers and editors.
if(NOT LVLA_SANITIZE)  # an instrumented module cannot be imported by a plain interpreter
  add_custom_command(TARGET lvla_python POST_BUILD
    COMMAND "${Python3_EXECUTABLE}" ${CMAKE_CURRENT_SOURCE_DIR}/stubgen.py $<TARGET_FILE_DIR:lvla_python>
            ${PROJECT_BINARY_DIR}/python
    COMMENT "lvla: type stubs of the Python module (python/lvla-stubs)" VERBATIM)
  install(DIRECTORY ${PROJECT_BINARY_DIR}/python/lvla-stubs DESTINATION ${LVLA_PYTHON_INSTALL_DIR} COMPONENT python
          FILES_MATCHING PATTERN "*.pyi")
endif()
