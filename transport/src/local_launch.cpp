// Local deployments: port selection, starting and reaping the node processes, and the limits
// every started process puts on itself.
#include <dmpc/transport/local_launch.hpp>
#include <dmpc/transport/zmq_exchange.hpp>

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <memory>
#include <set>
#include <thread>

#include <arpa/inet.h>
#include <netinet/in.h>
#include <signal.h>  // NOLINT(modernize-deprecated-headers): POSIX kill() and sigaction
#include <spawn.h>
#include <sys/prctl.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include "error_text.hpp"

// POSIX: the program declares environ itself (glibc declares it only under _GNU_SOURCE).
extern char** environ;  // NOLINT(readability-redundant-declaration)

namespace dmpc {
using detail::error_text;

namespace {

using Clock = std::chrono::steady_clock;

bool port_free(const in_addr& host, int port) {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  if (fd < 0) return false;
  const int one = 1;
  ::setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);  // as ZeroMQ binds
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr = host;
  a.sin_port = htons(static_cast<std::uint16_t>(port));
  const bool ok = ::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0;
  ::close(fd);
  return ok;
}

std::string own_executable() {
  char buf[4096];
  const ssize_t n = ::readlink("/proc/self/exe", buf, sizeof buf - 1);
  if (n <= 0) throw LaunchError(std::string("cannot read /proc/self/exe: ") + error_text(errno));
  return std::string(buf, static_cast<size_t>(n));
}

struct Running {
  ProcessOutcome outcome;
  bool running = false;
};

// Kills and reaps whatever still runs (a throw must not leave orphans behind).
void kill_all(std::vector<Running>& procs, bool at_timeout) {
  for (auto& p : procs)
    if (p.running) ::kill(p.outcome.pid, SIGKILL);
  for (auto& p : procs)
    if (p.running) {
      ::waitpid(p.outcome.pid, nullptr, 0);
      p.running = false;
      p.outcome.signal = SIGKILL;
      p.outcome.killed_at_timeout = at_timeout;
    }
}

// The checks of PortSearch::validate with the fields named under `prefix`.
void check_ports(const PortSearch& s, const std::string& prefix) {
  if (s.count < 1) throw InvalidArgument(prefix + ".count", "must be >= 1");
  if (s.first < 1 || s.first > 65535)
    throw InvalidArgument(prefix + ".first", "must be in 1 .. 65535");
  if (s.last < s.first || s.last > 65535)
    throw InvalidArgument(prefix + ".last", "must be in first .. 65535");
  in_addr a{};
  if (::inet_pton(AF_INET, s.host.c_str(), &a) != 1)
    throw InvalidArgument(prefix + ".host", "'" + s.host + "' is not an IPv4 address");
}

}  // namespace

void PortSearch::validate() const { check_ports(*this, "search"); }

std::vector<int> pick_free_ports(const PortSearch& search) {
  search.validate();
  in_addr host{};
  ::inet_pton(AF_INET, search.host.c_str(), &host);
  std::vector<int> ports;
  for (int p = search.first; p <= search.last && static_cast<int>(ports.size()) < search.count; ++p)
    if (port_free(host, p)) ports.push_back(p);
  if (static_cast<int>(ports.size()) < search.count)
    throw TransportError("only " + std::to_string(ports.size()) + " of " +
                         std::to_string(search.count) + " ports free on " + search.host + " in " +
                         std::to_string(search.first) + " .. " + std::to_string(search.last));
  return ports;
}

void LaunchOptions::validate() const {
  if (timeout.count() < 0) throw InvalidArgument("options.timeout", "is negative");
  if (poll_interval.count() < 1) throw InvalidArgument("options.poll_interval", "must be >= 1 ms");
  if (restart_delay.count() < 0) throw InvalidArgument("options.restart_delay", "is negative");
}

LaunchResult launch_local_processes(const std::vector<ProcessSpec>& processes,
                                    const LaunchOptions& options) {
  options.validate();
  if (processes.empty()) throw InvalidArgument("processes", "is empty");
  std::set<std::string> names;
  for (size_t i = 0; i < processes.size(); ++i) {
    const std::string field = "processes[" + std::to_string(i) + "].name";
    if (processes[i].name.empty()) throw InvalidArgument(field, "is empty");
    if (!names.insert(processes[i].name).second)
      throw InvalidArgument(field, "'" + processes[i].name + "' is used twice");
  }
  const std::string program = options.program.empty() ? own_executable() : options.program;

  std::vector<Running> procs;
  auto start = [&](const ProcessSpec& spec) {
    std::vector<char*> argv;
    // posix_spawn takes char* const argv[] for C's sake and does not write through it.
    argv.push_back(const_cast<char*>(program.c_str()));  // NOLINT(*-pro-type-const-cast)
    for (const auto& a : spec.args)
      argv.push_back(const_cast<char*>(a.c_str()));  // NOLINT(*-pro-type-const-cast)
    argv.push_back(nullptr);
    if (!spec.result_file.empty()) std::remove(spec.result_file.c_str());
    pid_t pid = -1;
    // glibc reports a failed exec here too (ENOENT, EACCES), not only a failed fork.
    const int rc = ::posix_spawn(&pid, program.c_str(), nullptr, nullptr, argv.data(), environ);
    if (rc != 0) {
      kill_all(procs, false);
      throw LaunchError("cannot start '" + program + "' for process '" + spec.name +
                        "': " + error_text(rc));
    }
    Running r;
    r.outcome.name = spec.name;
    r.outcome.result_file = spec.result_file;
    r.outcome.pid = static_cast<int>(pid);
    r.running = true;
    procs.push_back(std::move(r));
  };

  const auto t_start = Clock::now();
  for (const auto& spec : processes) start(spec);
  const auto give_up = t_start + options.timeout;
  struct Pending {
    ProcessSpec spec;
    Clock::time_point when;
  };
  std::vector<Pending> restarts;
  LaunchResult result;
  for (;;) {
    bool busy = false;
    for (size_t n = 0; n < procs.size(); ++n) {
      if (!procs[n].running) continue;
      int status = 0;
      const pid_t r = ::waitpid(procs[n].outcome.pid, &status, WNOHANG);
      if (r == 0) {
        busy = true;
        continue;
      }
      if (r < 0) {
        const int err = errno;
        procs[n].running = false;  // not ours to reap any more
        kill_all(procs, false);
        throw LaunchError("waitpid for process '" + procs[n].outcome.name +
                          "': " + error_text(err));
      }
      procs[n].running = false;
      if (WIFEXITED(status)) procs[n].outcome.exit_code = WEXITSTATUS(status);
      if (WIFSIGNALED(status)) procs[n].outcome.signal = WTERMSIG(status);
      if (options.restart) {
        std::optional<ProcessSpec> next = options.restart(procs[n].outcome);
        if (next) {
          if (next->name.empty() || !names.insert(next->name).second) {
            kill_all(procs, false);
            throw InvalidArgument("restart", "returned the name '" + next->name +
                                                 "', empty or of another process");
          }
          restarts.push_back({std::move(*next), Clock::now() + options.restart_delay});
        }
      }
    }
    for (auto it = restarts.begin(); it != restarts.end();) {
      busy = true;
      if (Clock::now() >= it->when) {
        start(it->spec);
        it = restarts.erase(it);
      } else {
        ++it;
      }
    }
    if (!busy) break;
    if (options.on_poll) {
      std::vector<ProcessOutcome> running;
      for (const auto& p : procs)
        if (p.running) running.push_back(p.outcome);
      std::vector<std::string> kill;
      try {
        kill = options.on_poll(running);
      } catch (...) {
        kill_all(procs, false);  // a throwing callback must not leave orphans either
        throw;
      }
      for (const auto& name : kill) {
        const auto it = std::find_if(procs.begin(), procs.end(), [&](const Running& p) {
          return p.running && p.outcome.name == name;
        });
        if (it == procs.end()) {
          kill_all(procs, false);
          throw InvalidArgument("on_poll", "returned '" + name + "', which is not running");
        }
        ::kill(it->outcome.pid, SIGKILL);  // reaped (and maybe restarted) by the next sweep
      }
    }
    if (Clock::now() > give_up) {
      result.timed_out = true;
      kill_all(procs, true);
      break;
    }
    std::this_thread::sleep_for(options.poll_interval);
  }
  result.wall_seconds = std::chrono::duration<double>(Clock::now() - t_start).count();
  for (auto& p : procs) result.processes.push_back(std::move(p.outcome));
  return result;
}

void LocalDeploymentOptions::validate() const {
  if (controllers < 1) throw InvalidArgument("options.controllers", "must be >= 1");
  PortSearch p = ports;
  p.count = controllers + 1;
  check_ports(p, "options.ports");
  if (!controller_args.empty() && static_cast<int>(controller_args.size()) != controllers)
    throw InvalidArgument("options.controller_args",
                          "must be empty or hold one list per controller");
  if (results.empty()) throw InvalidArgument("options.results", "is empty");
  if (timeout.count() < 0) throw InvalidArgument("options.timeout", "is negative");
  if (max_restarts < 0) throw InvalidArgument("options.max_restarts", "is negative");
  struct stat st {};
  if (!curve_keys.empty() && (::stat(curve_keys.c_str(), &st) != 0 || !S_ISDIR(st.st_mode)))
    throw InvalidArgument("options.curve_keys", "'" + curve_keys + "' is not a directory");
}

LocalDeployment plan_local_deployment(const LocalDeploymentOptions& o) {
  o.validate();
  LocalDeployment d;
  PortSearch search = o.ports;
  search.count = o.controllers + 1;
  d.ports = pick_free_ports(search);
  std::string list;
  for (int p : d.ports) {
    d.endpoints.push_back("tcp://" + o.ports.host + ":" + std::to_string(p));
    list += (list.empty() ? "" : ",") + d.endpoints.back();
  }
  // The shared part of every command line: arguments, endpoints, result file.
  auto spec = [o, list](const std::string& name, std::vector<std::string> args) {
    args.insert(args.end(), o.args.begin(), o.args.end());
    const std::string out = o.results + name + ".json";
    args.insert(args.end(), {"--endpoints", list, "--out", out});
    if (!o.curve_keys.empty()) args.insert(args.end(), {"--curve-keys", o.curve_keys});
    return ProcessSpec{name, std::move(args), out};
  };
  d.processes.push_back(spec("plant", {"--role", "plant"}));
  for (int i = 0; i < o.controllers; ++i) {
    std::vector<std::string> a{"--role", "controller", "--id", std::to_string(i)};
    if (!o.controller_args.empty())
      a.insert(a.end(), o.controller_args[static_cast<size_t>(i)].begin(),
               o.controller_args[static_cast<size_t>(i)].end());
    d.processes.push_back(spec("controller" + std::to_string(i), a));
  }
  d.launch.program = o.program;
  d.launch.timeout = o.timeout;
  if (o.restart_after.count() >= 0 && o.max_restarts > 0) {
    d.launch.restart_delay = o.restart_after;
    const int n = o.controllers, most = o.max_restarts;
    // Restarts so far per controller, shared by the copies of the rule.
    auto done = std::make_shared<std::vector<int>>(static_cast<size_t>(n), 0);
    d.launch.restart = [spec, n, most,
                        done](const ProcessOutcome& ended) -> std::optional<ProcessSpec> {
      if (ended.signal != SIGKILL) return std::nullopt;
      for (int i = 0; i < n; ++i) {
        const std::string base = "controller" + std::to_string(i);
        // The first start or one of its restarts: "controller<i>" or "controller<i>-rejoin*".
        if (ended.name != base && ended.name.rfind(base + "-rejoin", 0) != 0) continue;
        int& count = (*done)[static_cast<size_t>(i)];
        if (count >= most) return std::nullopt;
        ++count;
        ProcessSpec s = spec(base + "-rejoin" + (count == 1 ? "" : std::to_string(count)),
                             {"--role", "controller", "--id", std::to_string(i)});
        s.args.emplace_back("--rejoin");
        return s;
      }
      return std::nullopt;
    };
  }
  return d;
}

long resident_kib(int pid) {
  std::ifstream f("/proc/" + std::to_string(pid) + "/status");
  std::string line;
  while (std::getline(f, line))
    if (line.rfind("VmRSS:", 0) == 0) return std::strtol(line.c_str() + 6, nullptr, 10);
  return -1;  // gone, or a zombie (no VmRSS line)
}

bool end_with_launcher(std::chrono::seconds lifetime) {
  if (lifetime.count() < 1) throw InvalidArgument("lifetime", "must be >= 1 s");
  ::alarm(static_cast<unsigned>(lifetime.count()));
  ::prctl(PR_SET_PDEATHSIG, SIGKILL);
  return ::getppid() != 1;  // the parent died before prctl: the signal will never come
}

}  // namespace dmpc
