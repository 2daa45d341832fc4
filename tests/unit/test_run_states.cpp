// The queue's state machine (service/src/run_states.*): the table against the diagram of
// docs/service.md, every (from, to) pair through the one function that changes a run's state,
// on a real SQLite file, and the invariants the header states.
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>
#include <stdexcept>
#include <string>
#include <tuple>

#include "db.hpp"
#include "run_states.hpp"

namespace rubble::service {
namespace {

namespace fs = std::filesystem;

constexpr v1::RunState kStates[] = {v1::RUN_STATE_WAITING,   v1::RUN_STATE_QUEUED, v1::RUN_STATE_RUNNING,
                                    v1::RUN_STATE_SUCCEEDED, v1::RUN_STATE_FAILED, v1::RUN_STATE_CANCELLED};

std::string node(v1::RunState s) { return s == v1::RUN_STATE_UNSPECIFIED ? "[*]" : state_name(s); }

// The diagram the table implies, as docs/service.md writes it.
std::string diagram_of_table() {
  std::string out = "stateDiagram-v2\n";
  for (const RunTransition& t : run_transitions())
    out += "    " + node(t.from) + " --> " + node(t.to) + " : " + t.trigger + "\n";
  return out;
}

// The ```mermaid block under "## Run life cycle" in docs/service.md.
std::string diagram_in_docs() {
  std::ifstream in(fs::path(RUBBLE_SOURCE_DIR) / "docs" / "service.md");
  EXPECT_TRUE(in) << "cannot read docs/service.md";
  std::string line, block;
  bool section = false, inside = false;
  while (std::getline(in, line)) {
    if (line.rfind("## ", 0) == 0) section = line == "## Run life cycle";
    if (!section) continue;
    if (!inside && line == "```mermaid") {
      inside = true;
    } else if (inside && line == "```") {
      break;
    } else if (inside) {
      block += line + "\n";
    }
  }
  return block;
}

TEST(RunStates, DiagramInDocsIsTheTable) {
  const std::string docs = diagram_in_docs();
  ASSERT_FALSE(docs.empty()) << "no ```mermaid block under '## Run life cycle' in docs/service.md";
  EXPECT_EQ(docs, diagram_of_table()) << "docs/service.md and service/src/run_states.cpp differ; the table "
                                         "implies:\n```mermaid\n"
                                      << diagram_of_table() << "```";
}

TEST(RunStates, TableHoldsEachPairOnceAndItsInvariants) {
  std::set<std::pair<int, int>> seen;
  for (const RunTransition& t : run_transitions()) {
    EXPECT_TRUE(seen.emplace(t.from, t.to).second) << node(t.from) << " -> " << node(t.to) << " twice";
    EXPECT_NE(t.from, t.to) << node(t.from) << " to itself is not a change";
    EXPECT_NE(t.to, v1::RUN_STATE_UNSPECIFIED);
    EXPECT_NE(t.from, v1::RUN_STATE_SUCCEEDED) << "a result, once stored, is never reopened";
    if (t.to == v1::RUN_STATE_RUNNING) {
      EXPECT_EQ(t.from, v1::RUN_STATE_QUEUED) << "only a lease makes a run RUNNING";
    }
    EXPECT_NE(std::string(t.trigger), "");
  }
  // Every state can be reached from a new row, and every unfinished state can be left.
  std::set<int> reached = {v1::RUN_STATE_UNSPECIFIED};
  for (bool grew = true; grew;) {
    grew = false;
    for (const RunTransition& t : run_transitions())
      if (reached.count(t.from) && reached.emplace(t.to).second) grew = true;
  }
  for (v1::RunState s : kStates) EXPECT_TRUE(reached.count(s)) << state_name(s) << " is unreachable";
  for (v1::RunState s : {v1::RUN_STATE_WAITING, v1::RUN_STATE_QUEUED, v1::RUN_STATE_RUNNING}) {
    bool leaves = false;
    for (const RunTransition& t : run_transitions()) leaves = leaves || t.from == s;
    EXPECT_TRUE(leaves) << state_name(s) << " is a dead end";
  }
}

class RunStatesDb : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("rubble-run-states-" + std::to_string(::getpid()));
    fs::create_directories(dir_);
    db_ = std::make_unique<Db>((dir_ / "runs.sqlite").string());
    db_->exec("CREATE TABLE runs(id TEXT PRIMARY KEY, state INTEGER NOT NULL, packing_id TEXT, note TEXT)");
  }
  void TearDown() override {
    db_.reset();
    fs::remove_all(dir_);
  }
  std::tuple<int, std::string> row(const std::string& id) {
    auto q = db_->query("SELECT state, COALESCE(note, '') FROM runs WHERE id = ?1", id);
    EXPECT_TRUE(q.step());
    return {q.i32(0), q.text(1)};
  }
  fs::path dir_;
  std::unique_ptr<Db> db_;
};

// Every (from, to) pair of the six states: the pairs of the table move the run and make the
// statement's other assignments; every other pair is refused before the database is touched.
TEST_F(RunStatesDb, EveryPairMovesOrIsRefused) {
  int allowed = 0, refused = 0;
  for (v1::RunState from : kStates) {
    for (v1::RunState to : kStates) {
      const std::string id = std::string(state_name(from)) + "->" + state_name(to);
      db_->query("INSERT INTO runs(id, state) VALUES (?1, ?2)", id, static_cast<int>(from)).run();
      if (transition_allowed(from, to)) {
        ++allowed;
        EXPECT_TRUE(move_run(*db_, id, from, to, "note = ?2", "moved")) << id;
        EXPECT_EQ(row(id), std::make_tuple(static_cast<int>(to), std::string("moved"))) << id;
      } else {
        ++refused;
        try {
          move_run(*db_, id, from, to, "note = ?2", "moved");
          ADD_FAILURE() << id << " was not refused";
        } catch (const std::logic_error& e) {
          const std::string what = e.what();
          EXPECT_NE(what.find(std::string(state_name(from)) + " -> " + state_name(to)), std::string::npos) << what;
        }
        EXPECT_EQ(row(id), std::make_tuple(static_cast<int>(from), std::string())) << id;
      }
    }
  }
  std::size_t table_pairs = 0;
  for (const RunTransition& t : run_transitions()) table_pairs += t.from != v1::RUN_STATE_UNSPECIFIED;
  EXPECT_EQ(allowed, static_cast<int>(table_pairs));
  EXPECT_EQ(allowed + refused, 36);
}

// A new row enters only into the states the table lets it (the store checks before inserting).
TEST(RunStates, NewRowsEnterOnlyWhereTheTableSays) {
  std::set<int> entries;
  for (v1::RunState to : kStates) {
    bool ok = true;
    try {
      require_transition(v1::RUN_STATE_UNSPECIFIED, to);
    } catch (const std::logic_error&) {
      ok = false;
    }
    EXPECT_EQ(ok, transition_allowed(v1::RUN_STATE_UNSPECIFIED, to)) << state_name(to);
    if (ok) entries.insert(to);
  }
  EXPECT_TRUE(entries.count(v1::RUN_STATE_QUEUED) && entries.count(v1::RUN_STATE_WAITING));
  EXPECT_FALSE(entries.count(v1::RUN_STATE_RUNNING) || entries.count(v1::RUN_STATE_SUCCEEDED));
}

// move_runs() moves only the selected runs that are in `from`: a run that has meanwhile left
// that state is not touched (a lost race shows as 0 moved, never as a wrong state).
TEST_F(RunStatesDb, OnlyRunsInTheFromStateMove) {
  db_->query("INSERT INTO runs(id, state, packing_id) VALUES ('a', ?1, 'p'), ('b', ?1, 'p'), ('c', ?2, 'p'), "
             "('d', ?1, 'q')",
             static_cast<int>(v1::RUN_STATE_WAITING), static_cast<int>(v1::RUN_STATE_CANCELLED))
      .run();
  EXPECT_EQ(move_runs(*db_, v1::RUN_STATE_WAITING, v1::RUN_STATE_QUEUED, "", "packing_id = ?1", "p"), 2);
  EXPECT_EQ(std::get<0>(row("a")), v1::RUN_STATE_QUEUED);
  EXPECT_EQ(std::get<0>(row("b")), v1::RUN_STATE_QUEUED);
  EXPECT_EQ(std::get<0>(row("c")), v1::RUN_STATE_CANCELLED);
  EXPECT_EQ(std::get<0>(row("d")), v1::RUN_STATE_WAITING);
  EXPECT_FALSE(move_run(*db_, "c", v1::RUN_STATE_QUEUED, v1::RUN_STATE_RUNNING, ""));
  EXPECT_EQ(std::get<0>(row("c")), v1::RUN_STATE_CANCELLED);
}

}  // namespace
}  // namespace rubble::service
