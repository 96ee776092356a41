//! The macro that `generated.rs` is written in: one [`message!`] per DBC
//! message gives its [`MessageSpec`](crate::spec::MessageSpec) and the module
//! of its signals. The E2E CRC (byte 0) and alive counter (low nibble of
//! byte 1), the same in every message but for their names, are spelled here
//! once, and a message's signal list is its module's signals in order (CRC,
//! counter, then the data signals), so neither is repeated per message.

/// One message of the contract and the module of its signals.
macro_rules! message {
    (
        $(#[$doc:meta])*
        $message:ident = $name:literal, id $id:literal, dlc $dlc:literal, from $sender:ident,
            every $cycle_ms:literal ms, $send_type:ident, data_id $data_id:literal, $kind:ident;
        $(#[$module_doc:meta])*
        mod $module:ident, e2e $crc:literal, $counter:literal;
        $(
            $(#[$signal_doc:meta])*
            $signal:ident = $signal_name:literal, bits $start_bit:literal + $len:literal,
                signed $signed:literal, scale $scale:literal, offset $offset:literal,
                range $min:literal ..= $max:literal, unit $unit:literal,
                values { $($raw:literal => $label:literal),* };
        )*
    ) => {
        $(#[$doc])*
        pub const $message: $crate::spec::MessageSpec = $crate::spec::MessageSpec {
            name: $name,
            id: $id,
            dlc: $dlc,
            sender: $crate::spec::Node::$sender,
            cycle_ms: $cycle_ms,
            send_type: $crate::spec::SendType::$send_type,
            data_id: $data_id,
            kind: $crate::spec::MessageKind::$kind,
            signals: &[$module::CRC, $module::COUNTER, $($module::$signal),*],
        };

        $(#[$module_doc])*
        pub mod $module {
            use $crate::spec::{SignalRole, SignalSpec};

            #[doc = concat!("`", $crc, "`: E2E CRC-8 SAE J1850 over E2EDataID and bytes 1..7.")]
            pub const CRC: SignalSpec = SignalSpec {
                name: $crc,
                start_bit: 0,
                len: 8,
                signed: false,
                scale: 1.0,
                offset: 0.0,
                min: 0.0,
                max: 255.0,
                unit: "",
                role: SignalRole::Crc,
                values: &[],
            };

            #[doc = concat!("`", $counter, "`: E2E alive counter, +1 per frame, wraps 15 -> 0.")]
            pub const COUNTER: SignalSpec = SignalSpec {
                name: $counter,
                start_bit: 8,
                len: 4,
                signed: false,
                scale: 1.0,
                offset: 0.0,
                min: 0.0,
                max: 15.0,
                unit: "",
                role: SignalRole::Counter,
                values: &[],
            };

            $(
                $(#[$signal_doc])*
                pub const $signal: SignalSpec = SignalSpec {
                    name: $signal_name,
                    start_bit: $start_bit,
                    len: $len,
                    signed: $signed,
                    scale: $scale,
                    offset: $offset,
                    min: $min,
                    max: $max,
                    unit: $unit,
                    role: SignalRole::Data,
                    values: &[$(($raw, $label)),*],
                };
            )*
        }
    };
}

pub(crate) use message;
