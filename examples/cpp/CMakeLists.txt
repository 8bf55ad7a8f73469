# Builds, against the libtorch inside the installed torch wheel:
#   arnac_step         replays a states file through an exported package (main.cpp);
#   arnac_controller   the arnac::Controller class a robot stack wraps (arnac/);
#   arnac_closed_loop  the run's closed loop on MuJoCo's C API (closed_loop.cpp), built when
#                      MUJOCO_DIR names the mujoco wheel's folder (its headers and library).
#
#   cmake -S examples/cpp -B build/cpp -DCMAKE_BUILD_TYPE=Release \
#     -DCMAKE_PREFIX_PATH="$(python -c 'import torch.utils; print(torch.utils.cmake_prefix_path)')" \
#     -DMUJOCO_DIR="$(python -c 'import mujoco, os; print(os.path.dirname(mujoco.__file__))')"
#   cmake --build build/cpp
cmake_minimum_required(VERSION 3.18)
project(arnac_examples LANGUAGES CXX)

find_package(Torch REQUIRED)
set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)

add_executable(arnac_step main.cpp)
target_link_libraries(arnac_step PRIVATE "${TORCH_LIBRARIES}")

add_library(arnac_controller STATIC arnac/controller.cpp)
target_include_directories(arnac_controller PUBLIC "${CMAKE_CURRENT_SOURCE_DIR}")
target_link_libraries(arnac_controller PUBLIC "${TORCH_LIBRARIES}")

set(MUJOCO_DIR "" CACHE PATH "the mujoco wheel's folder (os.path.dirname(mujoco.__file__))")
if(MUJOCO_DIR)
  # the wheel ships libmujoco.so.<version> and no unversioned symlink
  file(GLOB MUJOCO_LIBRARY "${MUJOCO_DIR}/libmujoco.so.*")
  if(NOT MUJOCO_LIBRARY OR NOT EXISTS "${MUJOCO_DIR}/include/mujoco/mujoco.h")
    message(FATAL_ERROR "MUJOCO_DIR=${MUJOCO_DIR} has no include/mujoco/mujoco.h and libmujoco.so.*")
  endif()
  list(GET MUJOCO_LIBRARY 0 MUJOCO_LIBRARY)
  add_executable(arnac_closed_loop closed_loop.cpp)
  target_include_directories(arnac_closed_loop PRIVATE "${MUJOCO_DIR}/include")
  target_link_libraries(arnac_closed_loop PRIVATE arnac_controller "${MUJOCO_LIBRARY}")
  set_target_properties(arnac_closed_loop PROPERTIES BUILD_RPATH "${MUJOCO_DIR}")
else()
  message(STATUS "MUJOCO_DIR not set: arnac_closed_loop is not built")
endif()
