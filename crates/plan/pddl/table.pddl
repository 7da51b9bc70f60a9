; The table domain's four skills for the TAMP layer of vigil-plan (issue 15). Written for vigil; the
; predicates are those of vigil_envs::table::predicates, the actions the primitives' symbolic
; preconditions and effects. Geometry (reachability, collisions) is STAP's job, not this file's.
(define (domain vigil-table)
  (:requirements :strips :typing :equality :negative-preconditions
                 :universal-preconditions :existential-preconditions :conditional-effects)
  (:types
    physobj - object
    movable unmovable - physobj
    tool box - movable
    rack - unmovable)
  (:constants table - unmovable)
  (:predicates
    (inhand ?a - movable)
    (on ?a - physobj ?b - physobj)
    (inworkspace ?a - physobj)
    (beyondworkspace ?a - physobj)
    (under ?a - movable ?b - unmovable)
    (infront ?a - physobj ?r - rack))

  ; Pick a supported object within reach; the hand is empty and nothing rests on it.
  (:action pick
    :parameters (?a - movable)
    :precondition (and
      (exists (?s - physobj) (on ?a ?s))
      (inworkspace ?a)
      (forall (?m - movable) (and (not (inhand ?m)) (not (on ?m ?a)))))
    :effect (and
      (inhand ?a)
      (forall (?s - physobj) (not (on ?a ?s)))
      (forall (?r - unmovable) (not (under ?a ?r)))))

  ; Place the held object on the table or the rack (within the workspace). STAP chooses where; the
  ; symbolic effect assumes a place out of the way of the rack (not in front of it).
  (:action place
    :parameters (?a - movable ?b - unmovable)
    :precondition (and (inhand ?a) (not (= ?a ?b)))
    :effect (and
      (not (inhand ?a))
      (on ?a ?b)
      (inworkspace ?a)
      (not (beyondworkspace ?a))
      (forall (?r - rack) (not (infront ?a ?r)))))

  ; Pull a box on the table towards the robot with the held tool.
  (:action pull
    :parameters (?a - box ?t - tool)
    :precondition (and (inhand ?t) (on ?a table) (not (inworkspace ?a)))
    :effect (and (inworkspace ?a) (not (beyondworkspace ?a))))

  ; Push a box on the table under the rack with the held tool; no other box may stand in front of
  ; the rack (it would block the push).
  (:action push
    :parameters (?a - box ?t - tool ?r - rack)
    :precondition (and (inhand ?t) (on ?a table) (inworkspace ?a) (not (under ?a ?r))
      (forall (?b - box) (or (= ?b ?a) (not (infront ?b ?r)))))
    :effect (under ?a ?r))
)
