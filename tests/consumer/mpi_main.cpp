// A downstream MPI program built against the installed package's lvla::mpi: each rank sums its
// slice of a batch and the ranks all-reduce it; run under mpiexec -n 2 by the consumer test.
#include <lvla/distributed/mpi.hpp>

#include <cstdlib>
#include <iostream>
#include <numeric>
#include <vector>

int main(int argc, char** argv) {
  lvla::MpiSession mpi(argc, argv);
  const auto world = mpi.world();
  const int rank = mpi.rank(), size = mpi.size();
  const int expected = argc > 1 ? std::atoi(argv[1]) : 2;
  if (!world) {
    std::cerr << "lvla_consumer_mpi: not started by an MPI launcher (run it under mpiexec -n " << expected << ")\n";
    return 1;
  }
  if (size != expected) {  // e.g. each process a job of its own: a launcher of another MPI library
    std::cerr << "lvla_consumer_mpi: expected " << expected << " ranks, got " << size
              << ": the launcher does not match the MPI library the program links\n";
    return 1;
  }
  std::vector<double> batch(10);
  std::iota(batch.begin(), batch.end(), 1.0);  // 1..10, sum 55
  const lvla::BatchSlice s = lvla::batch_slice(static_cast<lvla::Index>(batch.size()), size, rank);
  double part = std::accumulate(batch.begin() + s.begin, batch.begin() + s.end, 0.0);
  world->sum(&part, 1);
  world->barrier();
  if (part != 55.0) {
    std::cerr << "rank " << rank << ": all-reduced sum " << part << ", expected 55\n";
    return 1;
  }
  if (rank == 0) std::cout << "lvla::mpi consumer: " << size << " ranks, all-reduced sum " << part << "\n";
  return 0;
}
