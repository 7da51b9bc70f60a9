//! The symbolic layer of TAMP: skeletons from a goal, by breadth-first search over the table domain's
//! PDDL ([`DOMAIN_PDDL`], `crates/plan/pddl/table.pddl`), parsed with the `pddl` crate.
//!
//! - [`SymbolicDomain::table`]: the parsed domain, checked against what this search supports (typed
//!   STRIPS actions with negative, universal and existential preconditions, equality, and `forall`
//!   effects; no `when`, no fluents).
//! - [`SymbolicDomain::observe`]: the true scene's atoms (`on`, `inhand`, `inworkspace`,
//!   `beyondworkspace`, `under` over every typed tuple of its objects), as
//!   [`vigil_envs::table::predicates`] evaluates them. The objects' types come from their kinds: the
//!   hook is a `tool`, the rack a `rack`, boxes `box`, the table the constant `table`.
//! - [`SymbolicDomain::skeletons`]: the goal-reaching action sequences in order of length (breadth
//!   first, each symbolic state expanded once per depth), at most `max` of them and `max_depth` long;
//!   each is a skeleton STAP can plan.
//!
//! The geometry (reach, collisions, whether a box fits) is not in the PDDL: STAP's predicted success
//! decides between the skeletons ([`crate::run::Runner::tamp`]).

use std::collections::{BTreeSet, HashSet, VecDeque};

use pddl::{
    AtomicFormula, ConditionalEffect, Domain, GoalDefinition, Literal, Parser,
    PreconditionGoalDefinition, PreferenceGoalDefinition, PrimitiveEffect, StructureDef, Term,
    Type, TypedVariables,
};
use vigil_envs::table::predicates::holds;
use vigil_envs::table::{ObjectKind, Primitive, TableState};

use crate::{PlanError, Result};

/// The table domain in PDDL (embedded from `crates/plan/pddl/table.pddl`).
pub const DOMAIN_PDDL: &str = include_str!("../pddl/table.pddl");

/// A ground atom: predicate and arguments.
pub type Atom = (String, Vec<String>);

/// A symbolic state: the atoms that hold.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct SymbolicState(pub BTreeSet<Atom>);

/// One parsed action.
#[derive(Debug, Clone)]
struct Action {
    name: String,
    params: Vec<(String, String)>, // (variable without '?', type)
    pre: Vec<GoalDefinition>,
    effects: Vec<ConditionalEffect>,
}

/// The parsed domain with its type hierarchy.
#[derive(Debug, Clone)]
pub struct SymbolicDomain {
    /// `(type, parent)` pairs.
    parents: Vec<(String, String)>,
    /// `(constant, type)`.
    constants: Vec<(String, String)>,
    actions: Vec<Action>,
    /// Predicate names and arities.
    predicates: Vec<(String, Vec<String>)>,
}

/// An object of a problem and its type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TypedObject {
    /// Name.
    pub name: String,
    /// PDDL type.
    pub kind: String,
}

fn name_of<T: AsRef<str> + ?Sized>(x: &T) -> String {
    x.as_ref().to_owned()
}

fn unsupported(what: &str) -> PlanError {
    PlanError::Pddl {
        reason: format!("unsupported construct in the domain: {what}"),
    }
}

fn first_type(t: &Type) -> Result<String> {
    match t {
        Type::Exactly(p) => Ok(name_of(p)),
        Type::EitherOf(_) => Err(unsupported("`either` types")),
    }
}

fn typed_vars(v: &TypedVariables) -> Result<Vec<(String, String)>> {
    v.iter()
        .map(|t| Ok((name_of(t.value()), first_type(t.type_())?)))
        .collect()
}

fn flatten_pre(pre: &[PreconditionGoalDefinition], out: &mut Vec<GoalDefinition>) -> Result<()> {
    for p in pre {
        match p {
            PreconditionGoalDefinition::Preference(PreferenceGoalDefinition::Goal(g)) => {
                out.push(g.clone());
            }
            PreconditionGoalDefinition::Preference(_) => return Err(unsupported("preferences")),
            PreconditionGoalDefinition::Forall(vars, inner) => {
                let mut gs = Vec::new();
                flatten_pre(inner, &mut gs)?;
                out.push(GoalDefinition::ForAll(
                    vars.clone(),
                    Box::new(GoalDefinition::And(gs)),
                ));
            }
        }
    }
    Ok(())
}

/// A variable binding.
type Binding = Vec<(String, String)>;

fn lookup<'a>(b: &'a Binding, var: &str) -> Option<&'a str> {
    b.iter()
        .rev()
        .find(|(k, _)| k == var)
        .map(|(_, v)| v.as_str())
}

impl SymbolicDomain {
    /// The table domain ([`DOMAIN_PDDL`]).
    ///
    /// # Errors
    /// [`PlanError::Pddl`] if the text does not parse or uses what the search does not support.
    pub fn table() -> Result<Self> {
        Self::parse(DOMAIN_PDDL)
    }

    /// Parses a domain.
    ///
    /// # Errors
    /// [`PlanError::Pddl`] naming the parse error or the unsupported construct.
    pub fn parse(text: &str) -> Result<Self> {
        let domain = Domain::from_str(text).map_err(|e| PlanError::Pddl {
            reason: format!("the domain does not parse: {e}"),
        })?;
        let mut parents = Vec::new();
        for t in domain.types().values().iter() {
            parents.push((name_of(t.value()), first_type(t.type_())?));
        }
        let constants = domain
            .constants()
            .iter()
            .map(|t| Ok((name_of(t.value()), first_type(t.type_())?)))
            .collect::<Result<Vec<_>>>()?;
        let predicates = domain
            .predicates()
            .iter()
            .map(|p| {
                Ok((
                    name_of(p.predicate()),
                    typed_vars(p.variables())?
                        .into_iter()
                        .map(|v| v.1)
                        .collect(),
                ))
            })
            .collect::<Result<Vec<_>>>()?;
        let mut actions = Vec::new();
        for s in domain.structure().values() {
            let StructureDef::Action(a) = s else {
                return Err(unsupported("durative actions or derived predicates"));
            };
            let mut pre = Vec::new();
            flatten_pre(a.precondition(), &mut pre)?;
            actions.push(Action {
                name: name_of(a.symbol()),
                params: typed_vars(a.parameters())?,
                pre,
                effects: a.effect().as_ref().map(|e| e.to_vec()).unwrap_or_default(),
            });
        }
        Ok(Self {
            parents,
            constants,
            actions,
            predicates,
        })
    }

    /// The action names, in domain order.
    pub fn action_names(&self) -> Vec<&str> {
        self.actions.iter().map(|a| a.name.as_str()).collect()
    }

    fn is_a(&self, kind: &str, ancestor: &str) -> bool {
        let mut k = kind.to_owned();
        for _ in 0..32 {
            if k == ancestor || ancestor == "object" {
                return true;
            }
            match self.parents.iter().find(|(c, _)| *c == k) {
                Some((_, p)) => k.clone_from(p),
                None => return false,
            }
        }
        false
    }

    /// The objects of `state` with their PDDL types (the table as the domain's constant).
    pub fn objects(&self, state: &TableState) -> Vec<TypedObject> {
        state
            .objects
            .iter()
            .map(|o| TypedObject {
                name: o.name.clone(),
                kind: match o.kind {
                    ObjectKind::Table => self
                        .constants
                        .iter()
                        .find(|(c, _)| *c == o.name)
                        .map_or_else(|| "unmovable".to_owned(), |(_, t)| t.clone()),
                    ObjectKind::Rack => "rack".to_owned(),
                    ObjectKind::Hook => "tool".to_owned(),
                    ObjectKind::Box => "box".to_owned(),
                },
            })
            .collect()
    }

    fn of_type<'a>(&self, objects: &'a [TypedObject], kind: &str) -> Vec<&'a str> {
        objects
            .iter()
            .filter(|o| self.is_a(&o.kind, kind))
            .map(|o| o.name.as_str())
            .collect()
    }

    /// Every typed tuple of every predicate, evaluated on the true scene.
    ///
    /// # Errors
    /// [`PlanError::Env`] from the predicate evaluation (a predicate the domain names but the table
    /// domain does not know).
    pub fn observe(&self, state: &TableState) -> Result<SymbolicState> {
        let objects = self.objects(state);
        let mut atoms = BTreeSet::new();
        for (pred, types) in &self.predicates {
            let choices: Vec<Vec<&str>> = types.iter().map(|t| self.of_type(&objects, t)).collect();
            for tuple in cartesian(&choices) {
                if tuple.windows(2).any(|w| w[0] == w[1]) {
                    continue;
                }
                let text = format!("{pred}({})", tuple.join(", "));
                if holds(state, &text)? {
                    atoms.insert((
                        pred.clone(),
                        tuple.iter().map(|s| (*s).to_owned()).collect(),
                    ));
                }
            }
        }
        Ok(SymbolicState(atoms))
    }

    fn term(t: &Term, b: &Binding) -> Result<String> {
        match t {
            Term::Name(n) => Ok(name_of(n)),
            Term::Variable(v) => {
                lookup(b, v.as_ref())
                    .map(str::to_owned)
                    .ok_or_else(|| PlanError::Pddl {
                        reason: format!("unbound variable ?{}", name_of(v)),
                    })
            }
            Term::Function(_) => Err(unsupported("function terms")),
        }
    }

    fn atom(f: &AtomicFormula<Term>, b: &Binding) -> Result<Result<Atom, bool>> {
        match f {
            AtomicFormula::Predicate(p) => {
                let args = p
                    .values()
                    .iter()
                    .map(|t| Self::term(t, b))
                    .collect::<Result<Vec<_>>>()?;
                Ok(Ok((name_of(p.predicate()), args)))
            }
            AtomicFormula::Equality(e) => {
                Ok(Err(Self::term(e.first(), b)? == Self::term(e.second(), b)?))
            }
        }
    }

    fn holds_gd(
        &self,
        g: &GoalDefinition,
        s: &SymbolicState,
        b: &mut Binding,
        objects: &[TypedObject],
    ) -> Result<bool> {
        Ok(match g {
            GoalDefinition::AtomicFormula(f) => match Self::atom(f, b)? {
                Ok(a) => s.0.contains(&a),
                Err(eq) => eq,
            },
            GoalDefinition::Literal(l) => match l {
                Literal::AtomicFormula(f) => {
                    self.holds_gd(&GoalDefinition::AtomicFormula(f.clone()), s, b, objects)?
                }
                Literal::NotAtomicFormula(f) => {
                    !self.holds_gd(&GoalDefinition::AtomicFormula(f.clone()), s, b, objects)?
                }
            },
            GoalDefinition::And(gs) => {
                for g in gs {
                    if !self.holds_gd(g, s, b, objects)? {
                        return Ok(false);
                    }
                }
                true
            }
            GoalDefinition::Or(gs) => {
                for g in gs {
                    if self.holds_gd(g, s, b, objects)? {
                        return Ok(true);
                    }
                }
                false
            }
            GoalDefinition::Not(g) => !self.holds_gd(g, s, b, objects)?,
            GoalDefinition::Imply(a, c) => {
                !self.holds_gd(a, s, b, objects)? || self.holds_gd(c, s, b, objects)?
            }
            GoalDefinition::Exists(vars, g) => self.quantified(vars, g, s, b, objects, false)?,
            GoalDefinition::ForAll(vars, g) => self.quantified(vars, g, s, b, objects, true)?,
            GoalDefinition::FluentComparison(_) => return Err(unsupported("fluents")),
        })
    }
}

impl SymbolicDomain {
    /// Every binding of the typed variables `vars` to objects of their types.
    fn extensions(&self, vars: &TypedVariables, objects: &[TypedObject]) -> Result<Vec<Binding>> {
        let vars = typed_vars(vars)?;
        let choices: Vec<Vec<&str>> = vars.iter().map(|(_, t)| self.of_type(objects, t)).collect();
        Ok(cartesian(&choices)
            .into_iter()
            .map(|tuple| {
                vars.iter()
                    .zip(&tuple)
                    .map(|((v, _), o)| (v.clone(), (*o).to_owned()))
                    .collect()
            })
            .collect())
    }

    /// `forall` (`all`) or `exists` over the typed variables `vars`.
    fn quantified(
        &self,
        vars: &TypedVariables,
        g: &GoalDefinition,
        s: &SymbolicState,
        b: &mut Binding,
        objects: &[TypedObject],
        all: bool,
    ) -> Result<bool> {
        for ext in self.extensions(vars, objects)? {
            let n = b.len();
            b.extend(ext);
            let h = self.holds_gd(g, s, b, objects);
            b.truncate(n);
            if h? != all {
                return Ok(!all);
            }
        }
        Ok(all)
    }

    /// Applies `effects` under `b` to `next` (deletes first, then adds, as STRIPS).
    fn apply(
        &self,
        effects: &[ConditionalEffect],
        b: &mut Binding,
        objects: &[TypedObject],
        add: &mut Vec<Atom>,
        del: &mut Vec<Atom>,
    ) -> Result<()> {
        for e in effects {
            match e {
                ConditionalEffect::Effect(PrimitiveEffect::AtomicFormula(f)) => {
                    if let Ok(a) = Self::atom(f, b)? {
                        add.push(a);
                    }
                }
                ConditionalEffect::Effect(PrimitiveEffect::NotAtomicFormula(f)) => {
                    if let Ok(a) = Self::atom(f, b)? {
                        del.push(a);
                    }
                }
                ConditionalEffect::Effect(_) => return Err(unsupported("fluent effects")),
                ConditionalEffect::Forall(fa) => {
                    for ext in self.extensions(&fa.variables, objects)? {
                        let n = b.len();
                        b.extend(ext);
                        let r = self.apply(&fa.effects, b, objects, add, del);
                        b.truncate(n);
                        r?;
                    }
                }
                ConditionalEffect::When(_) => return Err(unsupported("`when` effects")),
            }
        }
        Ok(())
    }

    /// The actions applicable in `s` and the states they lead to.
    fn successors(
        &self,
        s: &SymbolicState,
        objects: &[TypedObject],
    ) -> Result<Vec<(Primitive, SymbolicState)>> {
        let mut out = Vec::new();
        for a in &self.actions {
            let choices: Vec<Vec<&str>> = a
                .params
                .iter()
                .map(|(_, t)| self.of_type(objects, t))
                .collect();
            for tuple in cartesian(&choices) {
                let mut b: Binding = a
                    .params
                    .iter()
                    .zip(&tuple)
                    .map(|((v, _), o)| (v.clone(), (*o).to_owned()))
                    .collect();
                let mut ok = true;
                for g in &a.pre {
                    if !self.holds_gd(g, s, &mut b, objects)? {
                        ok = false;
                        break;
                    }
                }
                if !ok {
                    continue;
                }
                let (mut add, mut del) = (Vec::new(), Vec::new());
                self.apply(&a.effects, &mut b, objects, &mut add, &mut del)?;
                let mut next = s.0.clone();
                for d in &del {
                    next.remove(d);
                }
                next.extend(add);
                let call = format!("{}({})", a.name, tuple.join(", "));
                out.push((Primitive::parse(&call)?, SymbolicState(next)));
            }
        }
        Ok(out)
    }

    /// Up to `max` action sequences of at most `max_depth` steps from `start` to a state where every
    /// atom of `goal` holds, shortest first (breadth first; a state reached again at the same or a
    /// greater depth is not expanded again).
    ///
    /// # Errors
    /// [`PlanError::Pddl`] for a goal naming an unknown predicate or object, or an unsupported
    /// construct met while searching.
    pub fn skeletons(
        &self,
        state: &TableState,
        start: &SymbolicState,
        goal: &[Atom],
        max: usize,
        max_depth: usize,
    ) -> Result<Vec<Vec<Primitive>>> {
        let objects = self.objects(state);
        for (p, args) in goal {
            let Some((_, types)) = self.predicates.iter().find(|(n, _)| n == p) else {
                return Err(PlanError::Pddl {
                    reason: format!(
                        "goal predicate `{p}` is not in the domain (it has {})",
                        self.predicates
                            .iter()
                            .map(|(n, _)| n.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                });
            };
            if types.len() != args.len() {
                return Err(PlanError::Pddl {
                    reason: format!(
                        "goal `{p}` takes {} arguments, got {}",
                        types.len(),
                        args.len()
                    ),
                });
            }
            if let Some(a) = args.iter().find(|a| !objects.iter().any(|o| &o.name == *a)) {
                return Err(PlanError::Pddl {
                    reason: format!(
                        "goal names `{a}`, which is not in the scene ({})",
                        objects
                            .iter()
                            .map(|o| o.name.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                });
            }
        }
        let reached = |s: &SymbolicState| goal.iter().all(|a| s.0.contains(a));
        let mut found = Vec::new();
        let mut seen: HashSet<SymbolicState> = HashSet::new();
        let mut queue: VecDeque<(SymbolicState, Vec<Primitive>)> = VecDeque::new();
        queue.push_back((start.clone(), Vec::new()));
        let mut depth_seen = 0;
        let mut frontier_seen: HashSet<SymbolicState> = HashSet::new();
        while let Some((s, path)) = queue.pop_front() {
            if path.len() > depth_seen {
                // A new depth: states first reached at the previous depth are now closed.
                seen.extend(frontier_seen.drain());
                depth_seen = path.len();
            }
            if reached(&s) {
                found.push(path);
                if found.len() >= max {
                    break;
                }
                continue;
            }
            if path.len() >= max_depth {
                continue;
            }
            for (call, next) in self.successors(&s, &objects)? {
                if seen.contains(&next) {
                    continue;
                }
                frontier_seen.insert(next.clone());
                let mut p = path.clone();
                p.push(call);
                queue.push_back((next, p));
            }
        }
        Ok(found)
    }

    /// The atoms the action sequence `plan` makes true from `start` that did not hold there (a STAP
    /// task's goal: what its skeleton achieves).
    ///
    /// # Errors
    /// As [`Self::after`].
    pub fn achieved(
        &self,
        state: &TableState,
        start: &SymbolicState,
        plan: &[Primitive],
    ) -> Result<Vec<Atom>> {
        let end = self.after(state, start, plan)?;
        Ok(end.0.difference(&start.0).cloned().collect())
    }

    /// The symbolic state after the action sequence `plan` from `start` (objects typed from `state`).
    ///
    /// # Errors
    /// [`PlanError::Skeleton`] naming the first step whose preconditions do not hold in the state
    /// before it.
    pub fn after(
        &self,
        state: &TableState,
        start: &SymbolicState,
        plan: &[Primitive],
    ) -> Result<SymbolicState> {
        let objects = self.objects(state);
        let mut s = start.clone();
        for (t, call) in plan.iter().enumerate() {
            let text = call.to_string().replace(' ', "");
            let next = self
                .successors(&s, &objects)?
                .into_iter()
                .find(|(c, _)| c.to_string().replace(' ', "") == text)
                .map(|(_, n)| n)
                .ok_or_else(|| PlanError::Skeleton {
                    step: t,
                    call: call.to_string(),
                    reason: "its symbolic preconditions do not hold in the state before it".into(),
                })?;
            s = next;
        }
        Ok(s)
    }
}

/// Parses `on(red_box, rack)` into an atom.
///
/// # Errors
/// [`PlanError::Pddl`] naming the text.
pub fn parse_atom(text: &str) -> Result<Atom> {
    let t = text.trim();
    let (name, rest) = t.split_once('(').ok_or_else(|| PlanError::Pddl {
        reason: format!("`{t}` is not a proposition like on(red_box, rack)"),
    })?;
    let args = rest.strip_suffix(')').ok_or_else(|| PlanError::Pddl {
        reason: format!("`{t}` lacks its closing parenthesis"),
    })?;
    Ok((
        name.trim().to_owned(),
        args.split(',')
            .map(|a| a.trim().to_owned())
            .filter(|a| !a.is_empty())
            .collect(),
    ))
}

fn cartesian<'a>(choices: &[Vec<&'a str>]) -> Vec<Vec<&'a str>> {
    let mut out: Vec<Vec<&str>> = vec![Vec::new()];
    for c in choices {
        let mut next = Vec::with_capacity(out.len() * c.len());
        for prefix in &out {
            for v in c {
                let mut p = prefix.clone();
                p.push(*v);
                next.push(p);
            }
        }
        out = next;
    }
    out
}
