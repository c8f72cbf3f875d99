// Running a deployment as processes on one machine (tests, studies, the four-tank example):
// free ports to bind, starting the node processes, waiting for them with a timeout, restarting
// one that died, and making every started process end by itself. Linux (POSIX spawn,
// PR_SET_PDEATHSIG). docs/distributed.md, "Library pieces".
#pragma once

#include <chrono>
#include <functional>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

namespace dmpc {

/// Where pick_free_ports looks.
struct PortSearch {
  int count = 1;                   ///< ports wanted, >= 1
  int first = 5600;                ///< first port tried, 1 .. 65535
  int last = 65535;                ///< last port tried, first .. 65535
  std::string host = "127.0.0.1";  ///< the IPv4 address they must be free on
  /// Throws InvalidArgument naming "search.<field>".
  void validate() const;
};

/// The first `count` ports of [first, last], in increasing order, that can be bound on `host`
/// now (each is bound with SO_REUSEADDR, as ZeroMQ binds, and released at once: another
/// process may still take it before the node binds). Throws TransportError when fewer are
/// free. free_loopback_ports (zmq_exchange.hpp) lets the kernel choose instead.
std::vector<int> pick_free_ports(const PortSearch& search);

/// A process start or wait failure (the program cannot be run, waitpid fails).
class LaunchError : public std::runtime_error {
 public:
  /// what() is "dmpc::zmq launcher: <what>".
  explicit LaunchError(const std::string& what)
      : std::runtime_error("dmpc::zmq launcher: " + what) {}
};

/// One process to start: the program of LaunchOptions with these arguments.
struct ProcessSpec {
  std::string name;               ///< its name in the outcome, unique, not empty
  std::vector<std::string> args;  ///< argv[1..]
  /// Where it writes its result; removed before the start, so a file there afterwards is this
  /// process's. Empty: none.
  std::string result_file;
};

/// How a process ended.
struct ProcessOutcome {
  /// Its ProcessSpec::name.
  std::string name;
  std::string result_file;  ///< as in its ProcessSpec
  /// Its process id.
  int pid = -1;
  int exit_code = -1;              ///< its exit status; -1 when a signal ended it
  int signal = 0;                  ///< the signal that ended it; 0 when it exited
  bool killed_at_timeout = false;  ///< still running at the timeout, killed (signal SIGKILL)
};

/// How launch_local_processes runs its processes.
struct LaunchOptions {
  std::string program;  ///< the executable; empty: this process's own (/proc/self/exe)
  /// From the first start: every process still running after this is killed (SIGKILL).
  std::chrono::milliseconds timeout{60000};
  std::chrono::milliseconds poll_interval{5};  ///< between two waitpid sweeps, >= 1 ms
  /// Called when a process ends; the process it returns is started restart_delay later (under
  /// the same timeout). May be empty (no restarts).
  std::function<std::optional<ProcessSpec>(const ProcessOutcome& ended)> restart;
  /// The wait between a process's end and the start of its restart.
  std::chrono::milliseconds restart_delay{0};
  /// Called after every waitpid sweep with the processes running then (name, pid); each name
  /// it returns is killed with SIGKILL by the launcher (then reaped, and restarted if the
  /// restart rule says so, like any other end). For fault injection from outside the process
  /// and for monitoring (resident_kib). May be empty. A returned name that is not running
  /// throws InvalidArgument naming "on_poll".
  std::function<std::vector<std::string>(const std::vector<ProcessOutcome>& running)> on_poll;
  /// Throws InvalidArgument naming "options.<field>".
  void validate() const;
};

/// What launch_local_processes saw.
struct LaunchResult {
  std::vector<ProcessOutcome> processes;  ///< in start order (restarts after the first ones)
  bool timed_out = false;                 ///< the timeout killed what was left
  double wall_seconds = 0;                ///< from the first start to the last process's end
};

/// Starts every process of `processes` (in order), waits until all have ended and no restart
/// is due, or until the timeout (then kills the rest). Throws InvalidArgument naming
/// "processes", "processes[i].name", "options.<field>", "restart" (a returned name already
/// used) or "on_poll" (a returned name not running), and LaunchError when a process cannot be
/// started; on a throw after the first start, every process started is killed and reaped first.
LaunchResult launch_local_processes(const std::vector<ProcessSpec>& processes,
                                    const LaunchOptions& options);

/// A deployment of N controllers and a plant as processes of one program on this machine. The
/// program takes the node command line of four_tank_distributed:
///   --role plant | --role controller --id i    which node it is,
///   --endpoints e_0,...,e_N                    every node's PUB (controllers 0..N-1, the plant N),
///   --out `<file>`                             its result file,
///   --rejoin                                   (a restarted controller) join the running loop,
///   --curve-keys DIR                           (with curve_keys) the CURVE key files' directory.
struct LocalDeploymentOptions {
  int controllers = 0;            ///< N, >= 1
  PortSearch ports;               ///< where the N + 1 ports are looked for (its count is ignored)
  std::string program;            ///< empty: this process's own executable
  std::vector<std::string> args;  ///< every process gets these (after its role)
  /// Extra arguments of controller i's first start (fault injection, say): empty, or N lists.
  std::vector<std::vector<std::string>> controller_args;
  std::string results;  ///< process `name` writes `<results><name>.json`; not empty
  std::chrono::milliseconds timeout{60000};  ///< LaunchOptions::timeout
  /// A controller that SIGKILL ended is started again this long after, as "<name>-rejoin"
  /// with --rejoin (and without its controller_args). Negative: never.
  std::chrono::milliseconds restart_after{-1};
  /// How often each controller is restarted (restart_after >= 0), >= 0: the n-th restart of
  /// controller i is "controller<i>-rejoin" for n = 1, "controller<i>-rejoin<n>" after.
  int max_restarts = 1;
  /// The directory of the CURVE key files (curve.hpp: node i's `node<i>.key`,
  /// `node<i>.key_secret`; the plant is node N) every process gets as `--curve-keys DIR`, so
  /// that the links are authenticated and encrypted. Empty: no CURVE.
  std::string curve_keys;
  /// Throws InvalidArgument naming "options.<field>".
  void validate() const;
};

/// The planned deployment: ports, endpoints, the command lines and how to launch them.
struct LocalDeployment {
  std::vector<int> ports;              ///< node i's PUB port on ports.host
  std::vector<std::string> endpoints;  ///< "tcp://<host>:<port>" of node i
  std::vector<ProcessSpec> processes;  ///< "plant", then "controller0" .. "controller<N-1>"
  LaunchOptions launch;                ///< program, timeout and the restart rule
};

/// Picks the ports (pick_free_ports: TransportError when too few are free) and writes every
/// command line. Start it with launch_local_processes(d.processes, d.launch).
LocalDeployment plan_local_deployment(const LocalDeploymentOptions& options);

/// The resident set size (VmRSS of `/proc/PID/status`) of a running process in KiB; -1 when
/// it cannot be read (the process is gone, or not Linux).
long resident_kib(int pid);

/// For a process that launch_local_processes started: it ends after `lifetime` (SIGALRM, whose
/// default action terminates it) and when its parent dies (Linux parent-death signal,
/// SIGKILL), so no node outlives its launcher. Returns false when the parent is already gone
/// (then exit: nobody will reap this process). Throws InvalidArgument naming "lifetime" unless
/// it is 1 s or more.
bool end_with_launcher(std::chrono::seconds lifetime);

}  // namespace dmpc
