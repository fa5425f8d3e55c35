set(
    daqp_headers
    "${CMAKE_CURRENT_SOURCE_DIR}/api.h"
    "${CMAKE_CURRENT_SOURCE_DIR}/avi.h"
    "${CMAKE_CURRENT_SOURCE_DIR}/auxiliary.h"
    "${CMAKE_CURRENT_SOURCE_DIR}/bnb.h"
    "${CMAKE_CURRENT_SOURCE_DIR}/constants.h"
    "${CMAKE_CURRENT_SOURCE_DIR}/daqp.h"
    "${CMAKE_CURRENT_SOURCE_DIR}/daqp_prox.h"
    "${CMAKE_CURRENT_SOURCE_DIR}/eq_elim.h"
    "${CMAKE_CURRENT_SOURCE_DIR}/factorization.h"
    "${CMAKE_CURRENT_SOURCE_DIR}/hierarchical.h"
    "${CMAKE_CURRENT_SOURCE_DIR}/presolve.h"
    "${CMAKE_CURRENT_SOURCE_DIR}/types.h"
    "${CMAKE_CURRENT_SOURCE_DIR}/utils.h"
)

set(daqp_headers "${daqp_headers}" PARENT_SCOPE)
