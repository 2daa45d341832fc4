#pragma once
// The queue's state machine: the states of a run and the one table of the changes allowed
// between them. Every change of a run's state in the store goes through move_runs(), which
// refuses a pair this table does not hold; a new run's row enters from UNSPECIFIED, checked by
// require_transition() before it is inserted. The diagram in docs/service.md ("Run life cycle")
// is checked against this table by tests/unit/test_run_states.cpp, which prints the diagram the
// table implies when they differ.
//
// Invariants: a run leaves SUCCEEDED never; FAILED and CANCELLED only by a retry or a revival
// (back to WAITING or QUEUED, or CANCELLED -> FAILED when the packing a reviving campaign needs
// has failed); RUNNING is entered only from QUEUED, by a lease.
#include <span>
#include <string>
#include <string_view>

#include "db.hpp"
#include "rubble/v1/rubble.pb.h"

namespace rubble::service {

struct RunTransition {
  v1::RunState from;    // RUN_STATE_UNSPECIFIED: the run's row is new
  v1::RunState to;
  const char* trigger;  // what makes the change, as docs/service.md says it
};

// The table, in the order the diagram lists it.
std::span<const RunTransition> run_transitions();

// The state's name as the proto spells it without its prefix ("QUEUED"); "UNSPECIFIED" for any
// value that is not a state.
const char* state_name(v1::RunState s);

// True when the table holds (from, to).
bool transition_allowed(v1::RunState from, v1::RunState to);

// Throws std::logic_error naming both states unless the table holds (from, to): a change the
// table does not allow is a bug in the store, never something a client can cause.
void require_transition(v1::RunState from, v1::RunState to);

// The SQL text of a state (its enum number), for statements whose WHERE must spell the state as a
// constant so that SQLite uses the partial index of that state.
std::string sql_state(v1::RunState s);

// The one way a run's state changes: the runs in state `from` that `where` selects (an SQL
// condition on table runs; its parameters are ?1..?N, the arguments) move to `to`, and the
// assignments of `also` ("col = ?k, col2 = NULL", or empty) are made in the same statement.
// Returns how many runs moved. Refuses a pair the table does not hold (require_transition),
// before touching the database.
template <class... A>
std::int64_t move_runs(Db& db, v1::RunState from, v1::RunState to, std::string_view also, std::string_view where,
                       const A&... args) {
  require_transition(from, to);
  std::string sql = "UPDATE runs SET state = " + sql_state(to);
  if (!also.empty()) sql.append(", ").append(also);
  sql.append(" WHERE state = ").append(sql_state(from)).append(" AND (").append(where).append(")");
  db.query(sql.c_str(), args...).run();
  return db.changes();
}

// move_runs() for the one run `run_id` (?1 in `also`; its other parameters ?2..).
template <class... A>
bool move_run(Db& db, const std::string& run_id, v1::RunState from, v1::RunState to, std::string_view also,
              const A&... args) {
  return move_runs(db, from, to, also, "id = ?1", run_id, args...) > 0;
}

}  // namespace rubble::service
