// A small matrix written row by row: mat(2, 2, {1, 2, 3, 4}) is [[1, 2], [3, 4]].
#pragma once

#include <dmpc/core/types.hpp>

#include <initializer_list>

namespace dmpc_test {

inline dmpc::Matrix<double> mat(dmpc::Index r, dmpc::Index c, std::initializer_list<double> v) {
  dmpc::Matrix<double> m(r, c);
  auto it = v.begin();
  for (dmpc::Index i = 0; i < r; ++i)
    for (dmpc::Index j = 0; j < c; ++j) m(i, j) = *it++;
  return m;
}

}  // namespace dmpc_test
